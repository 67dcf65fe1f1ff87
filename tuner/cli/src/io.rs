//! The command line's own files: layered configs from presets, files and `--set` overrides;
//! torque tables for the open-loop controller; trajectory CSVs; figures. Everything is read and
//! written through the tuner's one reader and writer ([`funnelbot_tuner::files`]).

use std::path::{Path, PathBuf};

use funnelbot_env::{ConfigText, Layers, Resolved, Trajectory};

use funnelbot_tuner::TunerError;
use funnelbot_tuner::files::{read_input, write_atomic};

/// Build a config from an optional preset, config files merged in order, and `key=value`
/// overrides; loads the open-loop torque table (relative paths are relative to the config file
/// that names it, else to the working directory). Resolution and validation are the env's
/// ([`Layers::build_with_torque_table`]), as for every front end.
pub fn load_config(preset: Option<&str>, files: &[PathBuf], sets: &[String]) -> Result<Resolved, TunerError> {
    if preset.is_none() && files.is_empty() {
        return Err(TunerError::Usage("give a --preset NAME or a --config FILE (see --list-presets)".into()));
    }
    let texts = files
        .iter()
        .map(|f| Ok((f.display().to_string(), read_input(f, "a TOML config file (--config)")?)))
        .collect::<Result<Vec<_>, TunerError>>()?;
    let named: Vec<ConfigText<'_>> = texts.iter().map(|(name, text)| ConfigText { name, text }).collect();
    let layers = Layers::from_sources(preset, &named, sets)?;
    // A relative torque table is found beside the last config file.
    let table_dir = files.last().and_then(|f| f.parent()).map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    // The open-loop table is data, not config: read it here and hand it to the library.
    let Some(path) = layers.torque_table_path() else {
        return Ok(layers.build()?);
    };
    if path.is_empty() {
        return Err(TunerError::Usage(
            "controller.kind = \"open_loop\" needs controller.torque_table = \"file.csv\"".into(),
        ));
    }
    let full = if Path::new(path).is_absolute() { PathBuf::from(path) } else { table_dir.join(path) };
    let samples = read_torque_table(&full)?;
    Ok(layers.build_with_torque_table(Some(samples))?)
}

/// Read a CSV with a header row and columns t,tau1,tau2 (s, N·m, N·m).
pub fn read_torque_table(path: &Path) -> Result<Vec<[f64; 3]>, TunerError> {
    let bad = |line: usize, message: String| TunerError::Table { path: path.to_path_buf(), line, message };
    // Through the one reader: a regular file of bounded size (not /dev/zero, not a FIFO).
    let text = read_input(path, "a torque table (CSV with columns t,tau1,tau2)")?;
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(text.as_bytes());
    let header: Vec<String> = reader.headers().map_err(|e| bad(1, e.to_string()))?.iter().map(str::to_string).collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| bad(1, format!("missing column `{name}` (need t,tau1,tau2)")))
    };
    let idx = [col("t")?, col("tau1")?, col("tau2")?];
    let mut rows = Vec::new();
    for (n, rec) in reader.records().enumerate() {
        let line = n + 2;
        let rec = rec.map_err(|e| bad(line, e.to_string()))?;
        let mut row = [0.0; 3];
        for (k, &i) in idx.iter().enumerate() {
            let field = rec.get(i).unwrap_or("");
            row[k] =
                field.parse().map_err(|_| bad(line, format!("`{field}` in column `{}` is not a number", header[i])))?;
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Render `fig` and write it to `path` with [`write_atomic`].
pub fn write_png(path: &Path, fig: &funnelbot_plot::Figure) -> Result<(), TunerError> {
    let png = funnelbot_plot::render_png(fig)
        .map_err(|e| TunerError::Figure { path: path.to_path_buf(), message: e.to_string() })?;
    write_atomic(path, &png)
}

/// The trajectory as CSV (SI units): `t`, then every per-joint column of
/// [`Trajectory::joint_columns`] as `{name}1,{name}2` (q, q̇, q_d, q̇_d, e, the active spec bound
/// and both sides, applied and commanded torque, voltage (with a DC motor only), r, ‖Ŵ‖, σ̂).
pub fn trajectory_csv(tr: &Trajectory) -> String {
    let mut names = vec!["t".to_string()];
    let mut cols: Vec<&[f64]> = vec![&tr.t];
    for (name, joints) in tr.joint_columns() {
        if joints[0].len() != tr.len() {
            continue; // not logged (voltage without a DC motor)
        }
        for (j, col) in joints.iter().enumerate() {
            names.push(format!("{name}{}", j + 1));
            cols.push(col);
        }
    }
    let mut out = names.join(",");
    out.push('\n');
    for k in 0..tr.len() {
        let row: Vec<String> = cols.iter().map(|c| format!("{}", c[k])).collect();
        out.push_str(&row.join(","));
        out.push('\n');
    }
    out
}
