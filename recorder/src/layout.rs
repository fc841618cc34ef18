//! A Foxglove layout made for one arm: its joint names and the controller's task axes decide
//! the plots (pure). `tdyn record --layout FILE` and `tdyn run --mcap` (run-layout.json)
//! write it; import it in Foxglove with *Layouts*, *Import from file*.
//!
//! Panels: the 3D view (`/robot` on `/tf`, the tool's pose and set-point), the event log
//! (`/log`), force and position against their set-points per task axis, the controller's
//! mode, joint angles and torques by joint name, the loop's timing, the controller status.

use serde_json::{Value, json};

use crate::scene;
use crate::schema;

/// What the layout is made for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LayoutFor {
    /// Joint names, base to tool.
    pub joints: Vec<String>,
    /// Task axis names in the trace's order (`x`, `y`, `z`, `rx`, `ry`, `rz`, or the paper's
    /// `y`, `z`).
    pub axes: Vec<String>,
}

fn path(value: String, label: String, enabled: bool) -> Value {
    json!({"value": value, "enabled": enabled, "timestampMethod": "receiveTime", "label": label})
}

fn plot(title: &str, paths: Vec<Value>) -> Value {
    json!({
        "title": title,
        "paths": paths,
        "showXAxisLabels": true,
        "showYAxisLabels": true,
        "showLegend": true,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": true,
        "isSynced": true,
        "xAxisVal": "timestamp",
        "sidebarDimension": 240
    })
}

fn is_rotation(axis: &str) -> bool {
    axis.starts_with('r')
}

/// The layout as Foxglove's layout JSON.
pub fn layout(arm: &LayoutFor) -> Value {
    let trace = schema::CONTROLLER_TRACE;
    let mut force = Vec::new();
    let mut position = Vec::new();
    for (i, a) in arm.axes.iter().enumerate() {
        let unit = if is_rotation(a) { "N m" } else { "N" };
        force.push(path(
            format!("{trace}.f[{i}]"),
            format!("{a} sensed [{unit}]"),
            true,
        ));
        force.push(path(
            format!("{trace}.f_d[{i}]"),
            format!("{a} set-point [{unit}]"),
            true,
        ));
        if !is_rotation(a) {
            position.push(path(format!("{trace}.x[{i}]"), a.to_string(), true));
            position.push(path(
                format!("{trace}.x_d[{i}]"),
                format!("{a} set-point"),
                true,
            ));
        }
    }
    for c in ["x", "y", "z"] {
        position.push(path(
            format!("{trace}.rot_err_rad.{c}"),
            format!("orientation error about {c} [rad]"),
            false,
        ));
    }
    let js = schema::JOINT_STATES;
    let joints = arm
        .joints
        .iter()
        .enumerate()
        .map(|(i, n)| path(format!("{js}.joints[{i}].position"), n.clone(), true))
        .collect();
    let mut torques = Vec::new();
    for (i, n) in arm.joints.iter().enumerate() {
        torques.push(path(
            format!("{}.tau_nm[{i}]", schema::JOINT_TORQUE),
            format!("{n} commanded"),
            true,
        ));
        torques.push(path(
            format!("{js}.joints[{i}].effort"),
            format!("{n} applied"),
            false,
        ));
    }
    let cs = schema::CONTROLLER_STATUS;
    let timing = ["wake_latency", "compute", "slack"]
        .iter()
        .map(|f| path(format!("{cs}.{f}.p99_us"), format!("{f} p99"), true))
        .collect();
    let axes = arm.axes.join(", ");
    json!({
        "configById": {
            "3D!arm": {
                "followTf": scene::WORLD_FRAME,
                "scene": {"enableStats": false},
                "transforms": {"showLabel": true, "axisScale": 0.5},
                "topics": {
                    (scene::ROBOT): {"visible": true},
                    (scene::TOOL_POSE): {"visible": true, "type": "axis", "axisScale": 0.6},
                    (scene::TOOL_POSE_SETPOINT): {"visible": true, "type": "arrow", "color": "#1f9d55"},
                },
            },
            "RosOut!events": {"searchTerms": [], "minLogLevel": 1, "topicToRender": scene::LOG},
            "Plot!force": plot(&format!("force vs set-point per task axis ({axes})"), force),
            "Plot!position": plot("tool position vs set-point [m]", position),
            "StateTransitions!mode": {
                "paths": [{"value": format!("{trace}.mode_name"), "timestampMethod": "receiveTime", "label": "controller mode"}],
                "isSynced": true
            },
            "Plot!joints": plot("joint angles [rad]", joints),
            "Plot!torques": plot("joint torques: commanded and applied", torques),
            "Plot!timing": plot("controller timing since start [us]", timing),
            "RawMessages!status": {"topicPath": cs, "diffEnabled": false, "diffMethod": "custom", "diffTopicPath": "", "showFullMessageForDiff": false, "expansion": "all"},
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": {"direction": "column", "first": "3D!arm", "second": "RosOut!events", "splitPercentage": 70},
            "second": {
                "direction": "row",
                "first": {
                    "direction": "column",
                    "first": "Plot!force",
                    "second": {"direction": "column", "first": "Plot!position", "second": "StateTransitions!mode", "splitPercentage": 75},
                    "splitPercentage": 50
                },
                "second": {
                    "direction": "column",
                    "first": {"direction": "column", "first": "Plot!joints", "second": "Plot!torques", "splitPercentage": 50},
                    "second": {"direction": "row", "first": "Plot!timing", "second": "RawMessages!status", "splitPercentage": 60},
                    "splitPercentage": 66
                },
                "splitPercentage": 50
            },
            "splitPercentage": 35
        }
    })
}

/// The layout as the text of a file (pretty JSON, a newline at the end).
pub fn layout_text(arm: &LayoutFor) -> String {
    let mut s = serde_json::to_string_pretty(&layout(arm)).expect("a JSON value serializes");
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> LayoutFor {
        LayoutFor {
            joints: vec!["joint1".into(), "joint2".into()],
            axes: vec!["y".into(), "z".into()],
        }
    }

    fn panda() -> LayoutFor {
        LayoutFor {
            joints: (1..=7).map(|i| format!("panda_joint{i}")).collect(),
            axes: ["x", "y", "z", "rx", "ry", "rz"].map(String::from).to_vec(),
        }
    }

    /// Every message path of a layout: (panel, path).
    fn paths(layout: &Value) -> Vec<(String, String)> {
        let mut out = Vec::new();
        for (id, panel) in layout["configById"].as_object().unwrap() {
            for p in panel["paths"].as_array().into_iter().flatten() {
                out.push((id.clone(), p["value"].as_str().unwrap().to_string()));
            }
            for key in ["topicPath", "topicToRender"] {
                if let Some(t) = panel[key].as_str() {
                    out.push((id.clone(), t.to_string()));
                }
            }
            if let Some(topics) = panel["topics"].as_object() {
                out.extend(topics.keys().map(|t| (id.clone(), t.clone())));
            }
        }
        out
    }

    /// Every path names a channel a recording has and a field of its schema, with an index
    /// below the arm's joints or axes: a renamed field or a wrong index would leave an empty
    /// plot.
    fn check(arm: &LayoutFor) {
        let l = layout(arm);
        let all = paths(&l);
        assert!(all.len() >= 10, "{all:?}");
        let scene_channels = [
            scene::TF,
            scene::ROBOT,
            scene::TOOL_POSE,
            scene::TOOL_POSE_SETPOINT,
            scene::LOG,
        ];
        for (panel, p) in all {
            let (topic, rest) = p.split_once('.').unwrap_or((p.as_str(), ""));
            assert!(
                schema::CHANNELS.contains(&topic) || scene_channels.contains(&topic),
                "{panel}: {p}: no channel {topic}"
            );
            if rest.is_empty() {
                continue;
            }
            let mut fields = Vec::new();
            for part in rest.split('.') {
                let (name, index) = match part.split_once('[') {
                    Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
                    None => (part, None),
                };
                if let Some(i) = index {
                    let bound = if name == "joints" || name == "tau_nm" {
                        arm.joints.len()
                    } else {
                        arm.axes.len()
                    };
                    assert!(i < bound, "{p}: index {i} beyond {bound}");
                }
                fields.push(name);
            }
            if topic == schema::JOINT_STATES {
                assert_eq!(fields[0], "joints", "{p}");
                assert!(
                    ["position", "velocity", "effort", "name"].contains(&fields[1]),
                    "{p}"
                );
                continue;
            }
            let mut s: Value =
                serde_json::from_slice(&schema::json_schema(topic).unwrap().1).unwrap();
            for f in fields {
                s = s["properties"][f].clone();
                assert!(!s.is_null(), "{p}: no field {f}");
            }
        }
        // Every panel of the tree has a config, and the other way round.
        let mut in_tree = Vec::new();
        fn leaves(v: &Value, out: &mut Vec<String>) {
            match v {
                Value::String(s) => out.push(s.clone()),
                Value::Object(o) => {
                    leaves(&o["first"], out);
                    leaves(&o["second"], out);
                }
                _ => panic!("{v}"),
            }
        }
        leaves(&l["layout"], &mut in_tree);
        in_tree.sort();
        let mut configs: Vec<String> = l["configById"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        configs.sort();
        assert_eq!(in_tree, configs);
    }

    #[test]
    fn layouts_of_the_paper_arm_and_the_panda_plot_fields_that_exist() {
        check(&paper());
        check(&panda());
        let l = layout(&panda());
        // Joint plots by the arm's names, one line each; forces for all six axes.
        assert_eq!(
            l["configById"]["Plot!joints"]["paths"]
                .as_array()
                .unwrap()
                .len(),
            7
        );
        assert_eq!(
            l["configById"]["Plot!joints"]["paths"][6]["label"],
            "panda_joint7"
        );
        assert_eq!(
            l["configById"]["Plot!force"]["paths"]
                .as_array()
                .unwrap()
                .len(),
            12
        );
        // The paper's z is its task axis 1, the Panda's axis 2.
        assert!(layout_text(&paper()).contains("/controller_trace.x_d[1]"));
        assert_eq!(
            l["configById"]["Plot!position"]["paths"][4]["value"],
            "/controller_trace.x[2]"
        );
    }

    /// deploy/foxglove/tdyn-layout.json is the paper arm's generated layout, so it cannot
    /// drift from what the recorder writes.
    #[test]
    fn the_checked_in_layout_is_the_paper_arms_generated_one() {
        assert_eq!(
            include_str!("../../deploy/foxglove/tdyn-layout.json"),
            layout_text(&paper()),
            "regenerate it: tdyn record --layout deploy/foxglove/tdyn-layout.json --scenario deploy/scenarios/paper.toml"
        );
    }
}
