//! Embeds every TOML file under `presets/` as a built-in preset: writes the table
//! `PRESETS: &[(name, text)]` (name = path without `.toml`, `/`-separated, sorted) into
//! `$OUT_DIR/presets.rs`, which `src/presets.rs` includes.
//!
//! A build script rather than the `include_dir` crate: it is a dozen lines with no dependency,
//! the table is plain `include_str!`s that rustdoc and grep can read, and cargo reruns it when
//! a file is added, removed or changed (`rerun-if-changed` on the folder).

use std::path::{Path, PathBuf};
use std::{env, fs, io};

fn collect(dir: &Path, root: &Path, out: &mut Vec<(String, PathBuf)>) -> io::Result<()> {
    for entry in fs::read_dir(dir)? {
        let path = entry?.path();
        if path.is_dir() {
            println!("cargo:rerun-if-changed={}", path.display());
            collect(&path, root, out)?;
        } else if path.extension().is_some_and(|e| e == "toml") {
            let rel = path.strip_prefix(root).expect("under the root").with_extension("");
            let name = rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/");
            out.push((name, fs::canonicalize(&path)?));
        }
    }
    Ok(())
}

fn main() -> io::Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("presets");
    println!("cargo:rerun-if-changed={}", root.display());
    let mut files = Vec::new();
    collect(&root, &root, &mut files)?;
    files.sort();
    let mut table = String::from(
        "/// Every file of `env/presets/`: (name, TOML text), sorted by name.\npub(crate) const PRESETS: &[(&str, &str)] = &[\n",
    );
    for (name, path) in &files {
        table.push_str(&format!("    ({name:?}, include_str!({:?})),\n", path.display().to_string()));
    }
    table.push_str("];\n");
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR")).join("presets.rs");
    fs::write(out, table)
}
