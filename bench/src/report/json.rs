//! `bench.json`: the whole report, figures in nanoseconds. Histograms stay out (they are in
//! the PNGs); each row says how its figures were obtained (`figures_from`).

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::BenchReport;

impl BenchReport {
    /// Writes `bench.json` into `dir`.
    pub fn write_json(&self, dir: &Path) -> anyhow::Result<PathBuf> {
        let path = dir.join("bench.json");
        let text = serde_json::to_string_pretty(self).context("cannot serialize the report")?;
        std::fs::write(&path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{args, sample_part, vm};
    use super::*;

    #[test]
    fn json_carries_figures_in_ns_slices_machine_and_host_warning() {
        let report = BenchReport::assemble(
            &args(),
            vec![5, 5],
            vm(),
            vec![sample_part()],
            Some(18.3),
            Ok(()),
        );
        let v: serde_json::Value = serde_json::to_value(&report).unwrap();
        assert_eq!(v["units"], "ns");
        assert_eq!(v["slice_s"], serde_json::json!([5, 5]));
        assert_eq!(v["machine"]["virtual_machine"], true);
        assert_eq!(v["host_bound"], true);
        assert!(
            v["host_warning"]
                .as_str()
                .unwrap()
                .contains("MEASURE THE HOST, NOT TDYN")
        );
        assert!(v["verdict"].as_str().unwrap().starts_with("host-bound"));
        let part = &v["parts"][0];
        assert_eq!(part["rows"][0]["key"], "cyclictest");
        assert_eq!(part["rows"][0]["figures"]["p99_ns"], 800_000);
        assert!(
            part["rows"][0].get("dist").is_none(),
            "histograms stay out of the JSON"
        );
        assert_eq!(part["ratios"]["uds_p99_over_iceoryx2_event_p99"], 4.0);
        let locked = &part["loops"][2];
        assert_eq!(locked["mode"], "locked");
        assert_eq!(locked["tick"], "locked");
        assert_eq!(locked["wait"], "sleep");
        let spread = &locked["wake_p999_over_cyclictest_p999_per_slice"];
        assert_eq!(
            (spread["n"].as_u64(), spread["median"].as_f64()),
            (Some(2), Some(0.85))
        );
        assert_eq!(locked["rows"][0]["key"], "loop_wake_latency");
        assert_eq!(part["locked_comparisons"][0]["e2e_p50_over_state"], 1.2);
        assert_eq!(
            part["slices"][0]["loops"][2]["wake_p999_over_cyclictest_p999"],
            1.2
        );
        assert_eq!(
            v["modes"],
            serde_json::json!(["state", "locked", "locked+hybrid", "state+spin", "timer"])
        );
        assert_eq!(part["slices"][1]["cyclictest"]["p999_ns"], 2_000_000);
        assert_eq!(part["priority"]["requested"], 0);
    }
}
