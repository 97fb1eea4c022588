//! Engine parameters from the command line: a parameter file, then generic `--set key=value`
//! patches (through serde_json, so every field of [`Params`] is reachable), then the dedicated
//! flags.

use super::error::{CliError, Exit};
use super::ParamArgs;
use serde_json::{Map, Value};
use upres::Params;

/// Parameters as assembled from the command line.
#[derive(Clone, Debug)]
pub(crate) struct CliParams {
    /// The parameters (`lambda_c` is 0 when it was given nowhere).
    pub(crate) params: Params,
    /// True when λc was given (file, --set or --lambda-c).
    pub(crate) lambda_c_given: bool,
}

/// The parameter names (the keys of the parameter file), sorted.
pub(crate) fn valid_keys() -> Vec<String> {
    match serde_json::to_value(Params::default()) {
        Ok(Value::Object(m)) => m.keys().cloned().collect(),
        _ => Vec::new(),
    }
}

fn to_map(p: &Params) -> Result<Map<String, Value>, CliError> {
    match serde_json::to_value(p) {
        Ok(Value::Object(m)) => Ok(m),
        Ok(_) => Err(CliError::new(
            Exit::Software,
            "parameters do not serialize to an object",
        )),
        Err(e) => Err(CliError::new(
            Exit::Software,
            format!("cannot serialize the parameters: {e}"),
        )),
    }
}

/// Applies `key=value` patches; returns the keys that were set.
pub(crate) fn apply_sets(p: &mut Params, sets: &[String]) -> Result<Vec<String>, CliError> {
    let mut map = to_map(p)?;
    let mut keys = Vec::new();
    for s in sets {
        let Some((k, v)) = s.split_once('=') else {
            return Err(CliError::usage(format!(
                "--set {s}: expected KEY=VALUE, e.g. --set wave_speed=4"
            )));
        };
        let key = k.trim().replace('-', "_");
        if !map.contains_key(&key) {
            return Err(CliError::usage(format!(
                "--set {s}: unknown parameter `{key}`; valid keys: {}",
                valid_keys().join(", ")
            )));
        }
        let v = v.trim();
        // Values are JSON (numbers, true/false, null, arrays, objects); anything else is taken
        // as a string.
        let value: Value = serde_json::from_str(v).unwrap_or_else(|_| Value::String(v.into()));
        map.insert(key.clone(), value);
        if let Err(e) = serde_json::from_value::<Params>(Value::Object(map.clone())) {
            // Name the parameter: serde's message alone may not.
            return Err(CliError::usage(format!(
                "invalid parameter `{key}`: --set {s}: {e}"
            )));
        }
        keys.push(key);
    }
    *p = serde_json::from_value(Value::Object(map))
        .map_err(|e| CliError::usage(format!("invalid parameters from --set: {e}")))?;
    Ok(keys)
}

/// Assembles the parameters: file < `--set` < dedicated flags. Setting one of `lambda_f` /
/// `upres_factor` on the command line clears the other one if it came from the file.
pub(crate) fn build(a: &ParamArgs) -> Result<CliParams, CliError> {
    let mut p = match &a.params_file {
        Some(f) => {
            if !f.exists() {
                return Err(CliError::new(
                    Exit::NoInput,
                    format!("parameter file {} does not exist", f.display()),
                ));
            }
            Params::from_file(f).map_err(CliError::usage)?
        }
        None => Params::default(),
    };
    // A parameter file without lambda_c deserializes to the default 0 (= not given).
    let mut lambda_c_given = p.lambda_c != 0.0;
    let mut cli_keys = apply_sets(&mut p, &a.set)?;
    let mut flag = |name: &str| cli_keys.push(name.to_string());
    if let Some(v) = a.lambda_c {
        p.lambda_c = v;
        flag("lambda_c");
    }
    if let Some(v) = a.lambda_f {
        p.lambda_f = Some(v);
        flag("lambda_f");
    }
    if let Some(v) = a.upres_factor {
        p.upres_factor = Some(v);
        flag("upres_factor");
    }
    if let Some(v) = a.fps {
        p.fps = v;
        flag("fps");
    }
    if let Some(v) = a.iterations {
        p.iterations = v;
        flag("iterations");
    }
    if let Some(v) = a.iterations_first {
        p.iterations_first = v;
        flag("iterations_first");
    }
    if let Some(v) = a.wave_speed {
        p.wave_speed = v;
        flag("wave_speed");
    }
    if let Some(v) = a.amplitude {
        p.seed_amplitude = v;
        flag("seed_amplitude");
    }
    if let Some(v) = a.octaves {
        p.octaves = v;
        flag("octaves");
    }
    let set = |k: &str| cli_keys.iter().any(|c| c == k);
    if set("lambda_f") && !set("upres_factor") && p.lambda_f.is_some() {
        p.upres_factor = None;
    }
    if set("upres_factor") && !set("lambda_f") && p.upres_factor.is_some() {
        p.lambda_f = None;
    }
    lambda_c_given |= set("lambda_c");
    Ok(CliParams {
        params: p,
        lambda_c_given,
    })
}

/// Validates everything that does not depend on λc before any frame is read (with a
/// placeholder λc when it is still to be estimated). Errors name the parameter (exit 64).
pub(crate) fn prevalidate(cp: &CliParams) -> Result<(), CliError> {
    let mut p = cp.params.clone();
    if !cp.lambda_c_given {
        // Any λc compatible with λf will do: the other checks are relative.
        p.lambda_c = p.lambda_f.map_or(1.0, |lf| {
            if lf.is_finite() && lf > 0.0 {
                lf * 4.0
            } else {
                1.0
            }
        });
    }
    p.resolve().map(|_| ()).map_err(|e| {
        CliError::usage(format!(
            "{e} (set it with --set {}=VALUE or in the --params file)",
            e.name
        ))
    })
}

/// The keys whose values differ between two parameter sets, with both values.
pub(crate) fn diff(a: &Params, b: &Params) -> Vec<(String, String, String)> {
    let (Ok(ma), Ok(mb)) = (to_map(a), to_map(b)) else {
        return vec![("?".into(), format!("{a:?}"), format!("{b:?}"))];
    };
    let mut out = Vec::new();
    for (k, va) in &ma {
        let vb = mb.get(k).cloned().unwrap_or(Value::Null);
        if *va != vb {
            out.push((k.clone(), va.to_string(), vb.to_string()));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(sets: &[&str]) -> ParamArgs {
        ParamArgs {
            set: sets.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        }
    }

    #[test]
    fn set_patches_any_field() {
        let cp = build(&args(&[
            "wave_speed=4",
            "octaves=3",
            "advection_affine=false",
            "lambda-c=0.5",
            r#"obstacles=[{"type":"plane","point":[0,0,0],"normal":[0,1,0]}]"#,
        ]))
        .unwrap();
        assert_eq!(cp.params.wave_speed, 4.0);
        assert_eq!(cp.params.octaves, 3);
        assert!(!cp.params.advection_affine);
        assert_eq!(cp.params.obstacles.len(), 1);
        assert!(cp.lambda_c_given);
    }

    #[test]
    fn set_errors_name_the_key() {
        let e = build(&args(&["no_such=1"])).unwrap_err();
        assert_eq!(e.exit, Exit::Usage);
        let m = e.error.to_string();
        assert!(m.contains("no_such") && m.contains("wave_speed"), "{m}");
        let e = build(&args(&["iterations=-1"])).unwrap_err();
        assert!(e.error.to_string().contains("`iterations`"), "{}", e.error);
        let e = build(&args(&["iterations"])).unwrap_err();
        assert!(e.error.to_string().contains("KEY=VALUE"));
        let cp = build(&args(&["iterations=0"])).unwrap();
        let e = prevalidate(&cp).unwrap_err();
        assert!(e.error.to_string().contains("`iterations`"), "{}", e.error);
    }

    #[test]
    fn flags_override_sets_and_file_exclusivity() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.toml");
        std::fs::write(&f, "lambda_c = 0.2\nlambda_f = 0.05\nwave_speed = 2\n").unwrap();
        let a = ParamArgs {
            params_file: Some(f),
            set: vec!["wave_speed=3".into()],
            wave_speed: Some(5.0),
            upres_factor: Some(3.0),
            ..Default::default()
        };
        let cp = build(&a).unwrap();
        assert_eq!(cp.params.wave_speed, 5.0);
        assert_eq!(cp.params.lambda_f, None);
        assert_eq!(cp.params.upres_factor, Some(3.0));
        assert!(cp.lambda_c_given);
        prevalidate(&cp).unwrap();
    }

    #[test]
    fn missing_lambda_c_is_not_an_error_yet() {
        let cp = build(&args(&[])).unwrap();
        assert!(!cp.lambda_c_given);
        prevalidate(&cp).unwrap();
        let mut a = args(&[]);
        a.upres_factor = Some(0.5);
        let e = prevalidate(&build(&a).unwrap()).unwrap_err();
        assert!(e.error.to_string().contains("upres_factor"));
    }

    #[test]
    fn diff_lists_keys() {
        let a = Params::with_lambda_c(1.0);
        let mut b = a.clone();
        b.wave_speed = 3.0;
        b.octaves = 4;
        let d = diff(&a, &b);
        let keys: Vec<&str> = d.iter().map(|x| x.0.as_str()).collect();
        assert_eq!(keys, vec!["octaves", "wave_speed"]);
        assert!(diff(&a, &a).is_empty());
    }
}
