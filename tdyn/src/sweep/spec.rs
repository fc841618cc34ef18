//! What `--set KEY=VALUES` means: the key (a dotted path into the scenario file, with an
//! optional `[i]` for one element of an array), its values (a list `a,b,c`, a linear range
//! `a..b:n`, or a logarithmic one `a..b:n:log`), the grid or the seeded sample of points, and
//! how one point's values are written into the scenario's TOML.

use tdyn_launch::BadInput;

/// One value of a key.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A whole number.
    Int(i64),
    /// A number.
    Float(f64),
    /// `true` or `false`.
    Bool(bool),
    /// Anything else (a string such as `"zoh"`).
    Str(String),
}

impl Value {
    fn parse(s: &str) -> Value {
        let s = s.trim();
        if let Ok(i) = s.parse::<i64>() {
            return Value::Int(i);
        }
        if let Ok(f) = s.parse::<f64>() {
            return Value::Float(f);
        }
        match s {
            "true" => Value::Bool(true),
            "false" => Value::Bool(false),
            _ => Value::Str(s.trim_matches('"').to_string()),
        }
    }

    /// The value as a number, if it is one (plots, predictions of the bound).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Float(f) => Some(*f),
            _ => None,
        }
    }

    /// The value as written in sweep.csv.
    pub fn text(&self) -> String {
        match self {
            Value::Int(i) => i.to_string(),
            Value::Float(f) => format!("{f}"),
            Value::Bool(b) => b.to_string(),
            Value::Str(s) => s.clone(),
        }
    }

    /// The value as JSON.
    pub fn json(&self) -> serde_json::Value {
        match self {
            Value::Int(i) => (*i).into(),
            Value::Float(f) => serde_json::Number::from_f64(*f)
                .map_or(serde_json::Value::Null, serde_json::Value::Number),
            Value::Bool(b) => (*b).into(),
            Value::Str(s) => s.clone().into(),
        }
    }
}

/// How a key's values were given.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// `a,b,c`.
    List(Vec<Value>),
    /// `a..b:n` or `a..b:n:log`.
    Range {
        /// First value.
        from: f64,
        /// Last value.
        to: f64,
        /// Points of the grid.
        n: usize,
        /// Logarithmic spacing.
        log: bool,
    },
}

impl Values {
    /// The grid's values.
    pub fn grid(&self) -> Vec<Value> {
        match self {
            Values::List(v) => v.clone(),
            Values::Range { from, to, n, log } => (0..*n)
                .map(|i| {
                    let s = if *n == 1 {
                        0.0
                    } else {
                        i as f64 / (*n - 1) as f64
                    };
                    let v = if *log {
                        // To 12 significant digits: 1e5..1e9:5:log gives 1e6, not
                        // 999999.9999999995, and the same bits on every machine.
                        let v = (from.ln() + s * (to.ln() - from.ln())).exp();
                        format!("{v:.11e}").parse().unwrap_or(v)
                    } else {
                        from + s * (to - from)
                    };
                    // The ends exactly as written (exp(ln(x)) is not always x).
                    Value::Float(match i {
                        0 => *from,
                        i if i + 1 == *n => *to,
                        _ => v,
                    })
                })
                .collect(),
        }
    }

    /// One value drawn with `u` in [0, 1): a list's element, or a point of the range
    /// (uniform, or uniform in the logarithm).
    pub fn draw(&self, u: f64) -> Value {
        match self {
            Values::List(v) => v[((u * v.len() as f64) as usize).min(v.len() - 1)].clone(),
            Values::Range { from, to, log, .. } => Value::Float(if *log {
                (from.ln() + u * (to.ln() - from.ln())).exp()
            } else {
                from + u * (to - from)
            }),
        }
    }

    /// Whether the values are spaced logarithmically (the plots use a log axis).
    pub fn is_log(&self) -> bool {
        matches!(self, Values::Range { log: true, .. })
    }
}

/// One `--set`.
#[derive(Debug, Clone, PartialEq)]
pub struct SetSpec {
    /// The key as given (`plant.environment.stiffness_n_per_m`, `controller.model.mass_kg[0]`).
    pub key: String,
    /// The dotted path's parts.
    pub path: Vec<String>,
    /// One element of an array.
    pub index: Option<usize>,
    /// Its values.
    pub values: Values,
}

/// Most points of one key's range, and of a whole sweep.
pub const MAX_POINTS: usize = 100_000;

/// Parses one `--set KEY=VALUES`.
pub fn parse_set(arg: &str) -> Result<SetSpec, BadInput> {
    let bad = |m: String| BadInput(format!("--set {arg:?}: {m}"));
    let (key, vals) = arg.split_once('=').ok_or_else(|| {
        bad("expected KEY=VALUES, e.g. plant.environment.stiffness_n_per_m=1e5..1e9:9:log".into())
    })?;
    let key = key.trim();
    let (dotted, index) = match key.strip_suffix(']').and_then(|k| k.split_once('[')) {
        Some((k, i)) => (
            k,
            Some(i.parse::<usize>().map_err(|_| {
                bad(format!(
                    "{key}: the index in [] must be a whole number from 0"
                ))
            })?),
        ),
        None => (key, None),
    };
    let path: Vec<String> = dotted.split('.').map(str::to_string).collect();
    if path.len() < 2
        || path
            .iter()
            .any(|p| p.is_empty() || !p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
    {
        return Err(bad(format!(
            "{key}: a key is a dotted path of the scenario file, at least table.key (letters, digits, '_'), e.g. plant.torque_delay_cycles"
        )));
    }
    let values = parse_values(vals).map_err(|m| bad(format!("{key}: {m}")))?;
    Ok(SetSpec {
        key: key.to_string(),
        path,
        index,
        values,
    })
}

fn parse_values(s: &str) -> Result<Values, String> {
    let s = s.trim();
    if s.is_empty() {
        return Err("no values: give a list a,b,c or a range a..b:n or a..b:n:log".into());
    }
    if let Some((from, rest)) = s.split_once("..") {
        let form = "a range is a..b:n (n points, linear) or a..b:n:log";
        let mut parts = rest.split(':');
        let to = parts.next().unwrap_or_default();
        let n = parts.next().ok_or(format!("{s:?}: {form}"))?;
        let log = match parts.next() {
            None => false,
            Some("log") => true,
            Some(o) => return Err(format!("{s:?}: unknown spacing {o:?}; {form}")),
        };
        if parts.next().is_some() {
            return Err(format!("{s:?}: {form}"));
        }
        let num = |t: &str| {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or(format!("{s:?}: {t:?} is not a number; {form}"))
        };
        let (from, to) = (num(from)?, num(to)?);
        let n: usize = n
            .trim()
            .parse()
            .ok()
            .filter(|n| (1..=MAX_POINTS).contains(n))
            .ok_or(format!(
                "{s:?}: the number of points {n:?} must be a whole number from 1 to {MAX_POINTS}"
            ))?;
        if log && (from <= 0.0 || to <= 0.0) {
            return Err(format!(
                "{s:?}: a log range needs both ends above 0 (use a linear range a..b:n)"
            ));
        }
        return Ok(Values::Range { from, to, n, log });
    }
    let list: Vec<Value> = s.split(',').map(Value::parse).collect();
    if list
        .iter()
        .any(|v| matches!(v, Value::Str(t) if t.is_empty()))
    {
        return Err(format!("{s:?}: an empty value in the list"));
    }
    if list
        .iter()
        .any(|v| matches!(v, Value::Float(f) if !f.is_finite()))
    {
        return Err(format!("{s:?}: values must be finite"));
    }
    Ok(Values::List(list))
}

/// The points of a sweep: every combination (the first key outermost), or `sample` points
/// drawn with `seed`.
pub fn points(sets: &[SetSpec], sample: Option<(usize, u64)>) -> Result<Vec<Vec<Value>>, BadInput> {
    match sample {
        Some((n, seed)) => {
            let mut rng = SplitMix(seed);
            Ok((0..n)
                .map(|_| sets.iter().map(|s| s.values.draw(rng.unit())).collect())
                .collect())
        }
        None => {
            let grids: Vec<Vec<Value>> = sets.iter().map(|s| s.values.grid()).collect();
            let total = grids
                .iter()
                .try_fold(1usize, |acc, g| acc.checked_mul(g.len()))
                .filter(|t| *t <= MAX_POINTS)
                .ok_or_else(|| {
                    BadInput(format!(
                        "the grid has more than {MAX_POINTS} points: use fewer values, or --sample N --seed S"
                    ))
                })?;
            Ok((0..total)
                .map(|mut i| {
                    let mut p = vec![Value::Int(0); grids.len()];
                    for (k, g) in grids.iter().enumerate().rev() {
                        p[k] = g[i % g.len()].clone();
                        i /= g.len();
                    }
                    p
                })
                .collect())
        }
    }
}

/// SplitMix64: a small, fixed generator, so a seed means the same sample on every machine.
struct SplitMix(u64);

impl SplitMix {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// `v` as the TOML value that replaces `old` (the type the scenario uses: a whole number
/// where it has one, a float where it has a float).
fn toml_value(key: &str, v: &Value, old: Option<&toml::Value>) -> Result<toml::Value, String> {
    Ok(match (v, old) {
        (Value::Float(f), Some(toml::Value::Integer(_))) => {
            if f.fract() == 0.0 && f.abs() < 9e15 {
                toml::Value::Integer(*f as i64)
            } else {
                return Err(format!(
                    "{key} takes whole numbers, and {f} is not one (a range a..b:n gives every value between; list the values instead)"
                ));
            }
        }
        (Value::Int(i), Some(toml::Value::Float(_))) => toml::Value::Float(*i as f64),
        (Value::Int(i), _) => toml::Value::Integer(*i),
        (Value::Float(f), _) => toml::Value::Float(*f),
        (Value::Bool(b), _) => toml::Value::Boolean(*b),
        (Value::Str(s), _) => toml::Value::String(s.clone()),
    })
}

/// Writes `v` at `set`'s key into `doc`. A missing table or key is created (the scenario's
/// own check then refuses a key it does not know); an array key given one value gets it in
/// every element, or in element `[i]`.
pub fn apply(doc: &mut toml::Table, set: &SetSpec, v: &Value) -> Result<(), String> {
    let key = &set.key;
    let (last, tables) = set.path.split_last().expect("a key has two parts or more");
    let mut t = doc;
    for (depth, part) in tables.iter().enumerate() {
        let entry = t
            .entry(part.clone())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry.as_table_mut().ok_or_else(|| {
            format!(
                "{key}: {} is a value in the scenario, not a table",
                set.path[..=depth].join(".")
            )
        })?;
    }
    let old = t.get(last).cloned();
    let new = match (&old, set.index) {
        (Some(toml::Value::Array(a)), Some(i)) => {
            if i >= a.len() {
                return Err(format!(
                    "{key}: the scenario's {} has {} elements (index 0 to {})",
                    set.path.join("."),
                    a.len(),
                    a.len().saturating_sub(1)
                ));
            }
            let mut a = a.clone();
            a[i] = toml_value(key, v, a.get(i))?;
            toml::Value::Array(a)
        }
        (_, Some(_)) => {
            return Err(format!(
                "{key}: [i] picks an element of an array, and the scenario has no array {}",
                set.path.join(".")
            ));
        }
        (Some(toml::Value::Array(a)), None) if !a.is_empty() => toml::Value::Array(
            a.iter()
                .map(|e| toml_value(key, v, Some(e)))
                .collect::<Result<_, _>>()?,
        ),
        (old, None) => toml_value(key, v, old.as_ref())?,
    };
    t.insert(last.clone(), new);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_lists_give_the_values_written() {
        let s = parse_set("plant.environment.stiffness_n_per_m=1e5..1e9:5:log").unwrap();
        let g: Vec<f64> = s.values.grid().iter().filter_map(Value::as_f64).collect();
        assert_eq!(g.len(), 5);
        assert_eq!((g[0], g[4]), (1e5, 1e9));
        assert_eq!(g[2], 1e7, "{g:?}");
        let s = parse_set("plant.torque_delay_cycles=0,1,2").unwrap();
        assert_eq!(
            s.values.grid(),
            vec![Value::Int(0), Value::Int(1), Value::Int(2)]
        );
        let s = parse_set("a.b=0..1:3").unwrap();
        assert_eq!(
            s.values.grid(),
            vec![Value::Float(0.0), Value::Float(0.5), Value::Float(1.0)]
        );
    }

    #[test]
    fn bad_sets_name_what_to_fix() {
        for (arg, part) in [
            ("plant.x", "KEY=VALUES"),
            ("x=1", "dotted path"),
            ("a.b=", "no values"),
            ("a.b=1..2", "a range is"),
            ("a.b=-1..2:3:log", "above 0"),
            ("a.b=1..2:0", "number of points"),
            ("a.b[x]=1", "index"),
        ] {
            let e = parse_set(arg).unwrap_err();
            assert!(e.0.contains(part), "{arg}: {}", e.0);
        }
    }

    #[test]
    fn the_grid_runs_the_first_key_outermost_and_a_sample_repeats_with_its_seed() {
        let sets = [
            parse_set("a.x=1,2").unwrap(),
            parse_set("a.y=10,20,30").unwrap(),
        ];
        let p = points(&sets, None).unwrap();
        assert_eq!(p.len(), 6);
        assert_eq!(p[1], vec![Value::Int(1), Value::Int(20)]);
        assert_eq!(p[3], vec![Value::Int(2), Value::Int(10)]);
        let sets = [parse_set("a.x=1..2:2").unwrap()];
        let a = points(&sets, Some((5, 7))).unwrap();
        assert_eq!(a, points(&sets, Some((5, 7))).unwrap());
        assert_ne!(a, points(&sets, Some((5, 8))).unwrap());
    }

    #[test]
    fn apply_keeps_the_scenarios_types_and_fills_arrays() {
        let mut doc: toml::Table = toml::from_str("[p]\nn = 1\nx = 1.0\nm = [1.0, 2.0]\n").unwrap();
        apply(&mut doc, &parse_set("p.n=3").unwrap(), &Value::Float(3.0)).unwrap();
        apply(&mut doc, &parse_set("p.x=2").unwrap(), &Value::Int(2)).unwrap();
        apply(&mut doc, &parse_set("p.m=5").unwrap(), &Value::Float(5.0)).unwrap();
        apply(&mut doc, &parse_set("p.m[1]=7").unwrap(), &Value::Int(7)).unwrap();
        assert_eq!(doc["p"]["n"], toml::Value::Integer(3));
        assert_eq!(doc["p"]["x"], toml::Value::Float(2.0));
        assert_eq!(
            doc["p"]["m"],
            toml::Value::Array(vec![toml::Value::Float(5.0), toml::Value::Float(7.0)])
        );
        let e = apply(&mut doc, &parse_set("p.n=1").unwrap(), &Value::Float(1.5)).unwrap_err();
        assert!(e.contains("whole numbers"), "{e}");
    }
}
