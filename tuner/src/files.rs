//! The one reader of input files and the one writer of outputs: text inputs read with a clear
//! error for what is not one, and atomic writes (a killed run never leaves a half-written file).

use std::fs;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use crate::error::TunerError;

/// FNV-1a (64 bit) of `bytes`, as 16 hex digits: the hash the files this crate reads back
/// carry (checkpoints, `rounds.json`) and a job's id. It detects edits and changes; it is not a
/// cryptographic seal.
pub fn fnv_hex(bytes: &[u8]) -> String {
    use std::hash::Hasher;
    let mut h = fnv::FnvHasher::default();
    h.write(bytes);
    format!("{:016x}", h.finish())
}

/// The largest input file read (bytes): far above any config, checkpoint or `rounds.json` a run
/// writes, far below what would exhaust memory.
pub const MAX_INPUT_BYTES: u64 = 256 << 20;

/// Read an input text file: a regular file (a symbolic link to one is followed) of at most
/// [`MAX_INPUT_BYTES`]. A missing, unreadable, non-text or too large file, a directory, a device,
/// a FIFO or a socket is [`TunerError::Input`] (exit code 2) naming the path and `expected`, what
/// it should be; none of them is read, so `/dev/zero` cannot fill the memory nor a FIFO block.
pub fn read_input(path: &Path, expected: &str) -> Result<String, TunerError> {
    let refuse = |problem: String| TunerError::Input { path: path.to_path_buf(), problem, expected: expected.into() };
    let meta = fs::metadata(path).map_err(|e| TunerError::input(path, &e, expected))?;
    if !meta.is_file() {
        return Err(refuse(format!("it is {}, not a regular file", file_kind(&meta.file_type()))));
    }
    if meta.len() > MAX_INPUT_BYTES {
        return Err(refuse(format!("it has {} bytes, more than the {MAX_INPUT_BYTES} an input may have", meta.len())));
    }
    let file = fs::File::open(path).map_err(|e| TunerError::input(path, &e, expected))?;
    // The path may have been replaced between the check and the open: check what was opened.
    let opened = file.metadata().map_err(|e| TunerError::input(path, &e, expected))?;
    if !opened.is_file() {
        return Err(refuse(format!("it is {}, not a regular file", file_kind(&opened.file_type()))));
    }
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut std::io::Read::take(file, MAX_INPUT_BYTES + 1), &mut bytes)
        .map_err(|e| TunerError::input(path, &e, expected))?;
    if bytes.len() as u64 > MAX_INPUT_BYTES {
        return Err(refuse(format!("it grew past the {MAX_INPUT_BYTES} bytes an input may have")));
    }
    String::from_utf8(bytes).map_err(|_| refuse("not UTF-8 text".into()))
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

/// `DIR/lock`, held for as long as this value lives; dropping it deletes the file and releases
/// the lock.
#[derive(Debug)]
pub struct DirLock {
    path: PathBuf,
    _file: fs::File,
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // Deleted while still locked, so no other run can lock this file after we let it go.
        let _ = fs::remove_file(&self.path);
    }
}

/// Create `dir` if need be, lock `DIR/lock` (non-blocking) and write our pid and `command` into it: one run at a time
/// writes into an output directory, whichever command it is (`tune`, `falsify`, `mintorque`).
pub fn lock_dir(dir: &Path, command: &str) -> Result<DirLock, TunerError> {
    if fs::metadata(dir).is_ok_and(|m| !m.is_dir()) {
        // A usage error, not an I/O failure: `--out` names a file (exit 2, saying so).
        return Err(TunerError::OutputDir {
            path: dir.to_path_buf(),
            message: "it is a file, not a directory; give a directory (it is created if missing)".into(),
        });
    }
    fs::create_dir_all(dir).map_err(|source| TunerError::Io { path: dir.to_path_buf(), source })?;
    let path = dir.join("lock");
    let io = |source| TunerError::Io { path: path.clone(), source };
    // A file deleted by its holder between our open and our lock is not the lock any more:
    // try again on the path's current file.
    for _ in 0..8 {
        // Never through a symbolic link, nor into anything but a regular file: the lock is
        // truncated and written, and a link would aim that at any file the user can write.
        if let Ok(m) = fs::symlink_metadata(&path)
            && !m.file_type().is_file()
        {
            return Err(TunerError::OutputDir {
                path: dir.to_path_buf(),
                message: format!(
                    "{} is not a regular file (a symbolic link, a directory or a device); funnelbot locks and writes only its own regular file there: remove it",
                    path.display()
                ),
            });
        }
        let mut options = fs::OpenOptions::new();
        options.read(true).write(true).create(true).truncate(false);
        #[cfg(unix)]
        std::os::unix::fs::OpenOptionsExt::custom_flags(&mut options, libc::O_NOFOLLOW);
        let mut file = options.open(&path).map_err(io)?;
        let mut previous = String::new();
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let _ = file.read_to_string(&mut previous);
                return Err(TunerError::OutputDir {
                    path: dir.to_path_buf(),
                    message: format!(
                        "another run is writing into it ({}, {}); wait for it to finish or choose another --out",
                        holder(&previous),
                        path.display()
                    ),
                });
            }
            Err(fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        if !same_file(&file, &path) {
            continue;
        }
        file.read_to_string(&mut previous).map_err(io)?;
        if !previous.trim().is_empty() {
            eprintln!(
                "note: {} was left by a run that no longer holds it ({}, killed?); taking it over",
                path.display(),
                holder(&previous)
            );
        }
        file.set_len(0).map_err(io)?;
        file.rewind().map_err(io)?;
        writeln!(file, "pid {} {command}", std::process::id()).map_err(io)?;
        return Ok(DirLock { path, _file: file });
    }
    Err(TunerError::OutputDir {
        path: dir.to_path_buf(),
        message: format!("{} keeps being replaced by other runs; choose another --out", path.display()),
    })
}

/// What a lock file says about its holder.
fn holder(text: &str) -> String {
    match text.trim() {
        "" => "pid unknown".into(),
        t => t.to_string(),
    }
}

/// Whether the open `file` is still the file at `path` (not deleted or replaced since).
fn same_file(file: &fs::File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (file.metadata(), fs::symlink_metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (file, path);
        true
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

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

    /// Inputs that are not regular files are refused without being read: a device that never
    /// ends, a FIFO that would block, a link to either, a directory.
    #[cfg(unix)]
    #[test]
    fn special_files_are_refused_as_inputs_without_reading_them() {
        let dir = scratch("inputs");
        let cases = [("/dev/zero", "a device"), ("/dev/null", "a device")];
        for (path, kind) in cases {
            let e = read_input(Path::new(path), "a config").unwrap_err().to_string();
            assert!(e.contains(kind) && e.contains("not a regular file"), "{e}");
        }
        let fifo = dir.join("pipe");
        if std::process::Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success()) {
            let e = read_input(&fifo, "a config").unwrap_err().to_string();
            assert!(e.contains("a FIFO"), "{e}");
            let link = dir.join("to-pipe");
            std::os::unix::fs::symlink(&fifo, &link).unwrap();
            let e = read_input(&link, "a config").unwrap_err().to_string();
            assert!(e.contains("a FIFO"), "{e}");
        }
        let e = read_input(&dir, "a config").unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        fs::write(dir.join("ok.toml"), "a = 1\n").unwrap();
        assert_eq!(read_input(&dir.join("ok.toml"), "a config").unwrap(), "a = 1\n");
        fs::write(dir.join("bin"), [0xff, 0xfe]).unwrap();
        let e = read_input(&dir.join("bin"), "a config").unwrap_err().to_string();
        assert!(e.contains("not UTF-8"), "{e}");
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
