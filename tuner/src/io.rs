//! Files in and out, kept out of the pure env library: layered configs from presets, files
//! and `--set` overrides; torque tables for the open-loop controller; trajectory CSVs; atomic
//! writes (a killed run never leaves a half-written file).

use std::fs;
use std::path::{Path, PathBuf};

use funnelbot_env::{Layers, Resolved, Trajectory};

use crate::error::TunerError;

/// Build a config from an optional preset, config files merged in order, and `key=value`
/// overrides; loads the open-loop torque table (relative paths are relative to the config file
/// that names it, else to the working directory). Resolution and validation are the env's
/// ([`Layers::build_with_torque_table`]), as for every front end.
pub fn load_config(preset: Option<&str>, files: &[PathBuf], sets: &[String]) -> Result<Resolved, TunerError> {
    if preset.is_none() && files.is_empty() {
        return Err(TunerError::Usage("give a --preset NAME or a --config FILE (see --list-presets)".into()));
    }
    let mut layers = match preset {
        Some(name) => Layers::preset(name)?,
        None => Layers::default(),
    };
    let mut table_dir = PathBuf::from(".");
    for f in files {
        let text = read_input(f, "a TOML config file (--config)")?;
        layers.push_toml(&text).map_err(|e| TunerError::InFile { path: f.clone(), source: e })?;
        table_dir = f.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    }
    for s in sets {
        layers.set(s)?;
    }
    let controller = layers.table().get("controller");
    let needs_table = controller.and_then(|c| c.get("kind")).and_then(|k| k.as_str()).is_some_and(|k| k == "open_loop");
    if !needs_table {
        return Ok(layers.build()?);
    }
    // The open-loop table is data, not config: read it here and hand it to the library.
    let path = controller.and_then(|c| c.get("torque_table")).and_then(|p| p.as_str()).unwrap_or_default();
    if path.is_empty() {
        return Err(TunerError::Usage(
            "controller.kind = \"open_loop\" needs controller.torque_table = \"file.csv\"".into(),
        ));
    }
    let full = if Path::new(path).is_absolute() { PathBuf::from(path) } else { table_dir.join(path) };
    let samples = read_torque_table(&full)?;
    Ok(layers.build_with_torque_table(Some(samples))?)
}

/// Read an input text file; a missing, unreadable or non-text file, or a directory, is
/// [`TunerError::Input`] (exit code 2) naming the path and `expected`, what it should be.
pub fn read_input(path: &Path, expected: &str) -> Result<String, TunerError> {
    if path.is_dir() {
        return Err(TunerError::Input {
            path: path.to_path_buf(),
            problem: "it is a directory".into(),
            expected: expected.into(),
        });
    }
    fs::read_to_string(path).map_err(|e| TunerError::input(path, &e, expected))
}

/// Read a CSV with a header row and columns t,tau1,tau2 (s, N·m, N·m).
pub fn read_torque_table(path: &Path) -> Result<Vec<[f64; 3]>, TunerError> {
    let bad = |line: usize, message: String| TunerError::Table { path: path.to_path_buf(), line, message };
    let mut reader =
        csv::ReaderBuilder::new().trim(csv::Trim::All).from_path(path).map_err(|e| bad(0, e.to_string()))?;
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
    let png =
        funnelbot_plot::render_png(fig).map_err(|source| TunerError::Plot { path: path.to_path_buf(), source })?;
    write_atomic(path, &png)
}

/// Write bytes to `path` atomically: a temporary file beside it, flushed to disk, then renamed
/// over it, and the directory flushed too, so a killed run leaves either the old file or the new
/// one, never half of one. Only regular files are written: a path that names a directory, a
/// device, a FIFO, a socket or a symbolic link is refused (a rename would replace it). The
/// temporary file is removed on every error path.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TunerError> {
    write_atomic_with(path, |file| std::io::Write::write_all(file, bytes))
}

/// [`write_atomic`] with the writing of the temporary file given as `write` (the seam the
/// fault-injection tests use).
fn write_atomic_with(path: &Path, write: impl FnOnce(&mut fs::File) -> std::io::Result<()>) -> Result<(), TunerError> {
    let io = |source| TunerError::Io { path: path.to_path_buf(), source };
    let Some(name) = path.file_name().filter(|_| !path.as_os_str().to_string_lossy().ends_with('/')) else {
        return Err(TunerError::invalid("output path", path.display(), "a file path (it names a directory)"));
    };
    match fs::symlink_metadata(path) {
        Ok(m) if !m.file_type().is_file() => {
            let kind = file_kind(&m.file_type());
            return Err(TunerError::invalid(
                "output path",
                path.display(),
                format!("a regular file or a new path (it is {kind}; only regular files are replaced)"),
            ));
        }
        _ => {}
    }
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if let Some(file) = dir.ancestors().find(|a| a.is_file()) {
        return Err(TunerError::invalid(
            "output path",
            path.display(),
            format!("a path through directories (`{}` is a file)", file.display()),
        ));
    }
    fs::create_dir_all(dir).map_err(io)?;
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{}.{}-{n}.tmp", name.to_string_lossy(), std::process::id()));
    let written = (|| {
        let mut file = fs::File::create_new(&tmp)?;
        write(&mut file)?;
        file.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        return Err(io(e));
    }
    // The rename is durable once the directory entry is: flush the directory too (best effort:
    // not every file system lets a directory be opened for syncing).
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

fn file_kind(t: &fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
    }
    if t.is_dir() {
        "a directory"
    } else if t.is_symlink() {
        "a symbolic link"
    } else {
        "not a regular file"
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(dir: &Path) -> Vec<String> {
        fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect()
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("funnelbot-io-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_regular_file_is_replaced_whole_and_nothing_is_left_beside_it() {
        let dir = scratch("replace");
        let path = dir.join("out.json");
        write_atomic(&path, b"old").unwrap();
        write_atomic(&path, b"new contents").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"new contents");
        assert!(leftovers(&dir).is_empty(), "{:?}", leftovers(&dir));
        fs::remove_dir_all(&dir).unwrap();
    }

    /// A write that fails half-way (the disk fills up) leaves the old file as it was, no
    /// temporary file beside it, and an error naming the path and the cause.
    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary_file() {
        let dir = scratch("enospc");
        let path = dir.join("checkpoint.json");
        write_atomic(&path, b"old").unwrap();
        let e = write_atomic_with(&path, |f| {
            std::io::Write::write_all(f, b"half of the new")?;
            Err(std::io::Error::from_raw_os_error(28))
        })
        .unwrap_err();
        assert!(matches!(e, TunerError::Io { .. }), "{e:?}");
        let msg = e.to_string();
        assert!(msg.contains("checkpoint.json") && msg.contains("No space left on device"), "{msg}");
        assert_eq!(fs::read(&path).unwrap(), b"old");
        assert!(leftovers(&dir).is_empty(), "{:?}", leftovers(&dir));
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn directories_fifos_and_links_are_refused_not_replaced() {
        let dir = scratch("special");
        let sub = dir.join("sub");
        fs::create_dir(&sub).unwrap();
        let e = write_atomic(&sub, b"x").unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        assert!(sub.is_dir());
        fs::write(dir.join("file"), b"x").unwrap();
        let e = write_atomic(&dir.join("file").join("sub").join("out.csv"), b"x").unwrap_err().to_string();
        assert!(e.contains("a path through directories") && e.contains("file` is a file"), "{e}");
        let e = write_atomic(Path::new("newdir/"), b"x").unwrap_err().to_string();
        assert!(e.contains("directory"), "{e}");
        let fifo = dir.join("pipe");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success());
        if made {
            let e = write_atomic(&fifo, b"x").unwrap_err().to_string();
            assert!(e.contains("a FIFO"), "{e}");
        }
        #[cfg(unix)]
        {
            let link = dir.join("link");
            std::os::unix::fs::symlink(dir.join("target"), &link).unwrap();
            let e = write_atomic(&link, b"x").unwrap_err().to_string();
            assert!(e.contains("a symbolic link"), "{e}");
        }
        assert!(leftovers(&dir).is_empty(), "{:?}", leftovers(&dir));
        fs::remove_dir_all(&dir).unwrap();
    }
}
