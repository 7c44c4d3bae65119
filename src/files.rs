//! Files in and out, safely: every output is written to a temporary file in its own folder and
//! renamed into place ([`write_atomic`]), so a failure (a full disk, a crash, an error while
//! encoding) never leaves a half-written file behind.
//!
//! The one rule for outputs: an output replaces nothing but a regular file (never a device, a
//! FIFO, a socket, a directory, nor a link to one of them: [`write_atomic`] refuses them) and
//! never one of the run's inputs; a command checks each output before any work starts
//! ([`check_output`], [`check_output_dir`]: what it may replace, that it is none of the inputs
//! ([`refuse_same_file`]), that its folder exists and takes a new file). And
//! [`read_regular`] reads only regular files up to a size cap, so a FIFO, a device such as
//! `/dev/zero` or a directory is an error naming the file instead of an endless read.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically: into a new temporary file beside it (`.NAME.tmp-…` in
/// the same folder, so the rename never crosses file systems), flushed to disk, then renamed
/// over `path`. Readers see the old file or the whole new one, never a part; on any error the
/// temporary file is removed and `path` is left as it was. An existing file's permissions are
/// kept; when `path` is a symbolic link, the file it points to is replaced (as a plain write
/// would), not the link. Anything but a regular file at `path` (through links) is refused,
/// left as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let target = match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => std::fs::canonicalize(path).unwrap_or(path.into()),
        _ => path.to_path_buf(),
    };
    replaceable(&path.display().to_string(), path)?;
    let name = target
        .file_name()
        .ok_or_else(|| Error::input(path.display().to_string(), "is not a file name"))?;
    let dir = folder_of(&target);
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        if let Ok(m) = std::fs::metadata(&target) {
            file.set_permissions(m.permissions())?;
        }
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, &target)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io_error(path))
}

/// Errors (naming `name`) unless `path` is nothing yet or, through links, a regular file: the
/// only thing an output may replace.
fn replaceable(name: &str, path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) if !m.is_file() => Err(Error::input(
            name,
            format!(
                "{} is {}: an output replaces only a regular file (write it elsewhere)",
                path.display(),
                kind(&m.file_type())
            ),
        )),
        _ => Ok(()),
    }
}

/// The folder a file path lies in (`.` for a bare name).
fn folder_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Checks, before any work, that the output `path` (named `name`, e.g. `--out`) can be written
/// under the rule for outputs: it is nothing yet or a regular file, none of `inputs` (each
/// named, e.g. `("--weights", path)`), and its folder exists and takes a new file (a probe file
/// is created there and removed). Errors name the option and the path.
pub fn check_output(name: &str, path: &Path, inputs: &[(&str, &Path)]) -> Result<()> {
    replaceable(name, path)?;
    refuse_same_file(name, path, inputs)?;
    let dir = folder_of(path);
    if !dir.is_dir() {
        return Err(Error::input(
            name,
            format!(
                "{}: the folder {} does not exist",
                path.display(),
                dir.display()
            ),
        ));
    }
    static PROBE: AtomicU64 = AtomicU64::new(0);
    let probe = dir.join(format!(
        ".vertiformer-probe-{}-{}",
        std::process::id(),
        PROBE.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(|e| {
            Error::input(
                name,
                format!("{}: cannot write in {}: {e}", path.display(), dir.display()),
            )
        })?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Checks, before any work, the output folder `dir` (named `name`) and the `files` a command
/// will write in it: `dir` is a directory (created when missing, with its parents) and each
/// file passes [`check_output`] against `inputs`.
pub fn check_output_dir(
    name: &str,
    dir: &Path,
    files: &[&str],
    inputs: &[(&str, &Path)],
) -> Result<()> {
    if let Ok(m) = std::fs::metadata(dir)
        && !m.is_dir()
    {
        return Err(Error::input(
            name,
            format!(
                "{} is {}, not a folder",
                dir.display(),
                kind(&m.file_type())
            ),
        ));
    }
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    files
        .iter()
        .try_for_each(|f| check_output(name, &dir.join(f), inputs))
}

/// Whether `a` and `b` name the same existing file (through links, hard links, `..` or
/// different spellings): on unix by device and inode, elsewhere by canonical path. A path that
/// does not exist (an output not written yet) is no existing file's twin.
pub fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (std::fs::metadata(a), std::fs::metadata(b)) {
            (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
            (Ok(x), Ok(y)) => x == y,
            _ => false,
        }
    }
}

/// Errors when the output `output` (named `output_name`, e.g. `--output`) is the same file as
/// one of `inputs` (each named, e.g. `("--weights", path)`), so that writing it cannot replace
/// what the command reads.
pub fn refuse_same_file(output_name: &str, output: &Path, inputs: &[(&str, &Path)]) -> Result<()> {
    match inputs.iter().find(|(_, input)| same_file(output, input)) {
        Some((name, input)) => Err(Error::input(
            output_name,
            format!(
                "{} is the same file as {name} {}: refusing to overwrite an input \
                 (write the output elsewhere)",
                output.display(),
                input.display()
            ),
        )),
        None => Ok(()),
    }
}

/// Reads a whole regular file of at most `max_bytes` bytes. A directory, FIFO, socket or device
/// (`/dev/zero`, `/dev/stdin`) is an error naming the file, and so is a larger file (the read
/// stops after `max_bytes + 1` bytes even if the file grows meanwhile).
pub fn read_regular(path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    let (file, meta) = open_regular(path)?;
    let too_big = |len: u64| {
        Error::input(
            path.display().to_string(),
            format!("{len} bytes or more: larger than the {max_bytes} bytes allowed for this file"),
        )
    };
    if meta.len() > max_bytes {
        return Err(too_big(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(io_error(path))?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// The first `max_bytes` bytes of a regular file (all of it when shorter) and its length: what
/// a reader checks before reading a whole file. A directory, FIFO, socket or device is an error
/// naming the file, as for [`read_regular`].
pub fn read_head(path: &Path, max_bytes: u64) -> Result<(Vec<u8>, u64)> {
    let (file, meta) = open_regular(path)?;
    let mut head = Vec::new();
    file.take(max_bytes)
        .read_to_end(&mut head)
        .map_err(io_error(path))?;
    Ok((head, meta.len()))
}

/// Opens `path` for reading if it is a regular file, with its metadata: checked before opening
/// (opening a FIFO blocks until something writes to it) and again on the open file (the path
/// may have changed in between). Anything else is an error naming the file and what it is.
fn open_regular(path: &Path) -> Result<(std::fs::File, std::fs::Metadata)> {
    let not_regular = |meta: &std::fs::Metadata| {
        Error::input(
            path.display().to_string(),
            format!(
                "is not a regular file (it is {}): only regular files are read",
                kind(&meta.file_type())
            ),
        )
    };
    let meta = std::fs::metadata(path).map_err(io_error(path))?;
    if !meta.is_file() {
        return Err(not_regular(&meta));
    }
    let file = std::fs::File::open(path).map_err(io_error(path))?;
    let meta = file.metadata().map_err(io_error(path))?;
    if !meta.is_file() {
        return Err(not_regular(&meta));
    }
    Ok((file, meta))
}

/// A file type in words, for errors.
fn kind(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_fifo() {
            return "a pipe";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a plain file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("vertiformer-files-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn write_atomic_replaces_whole_files_and_leaves_no_temporary() {
        let d = dir("atomic");
        let p = d.join("out.bin");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        assert_eq!(
            std::fs::read_dir(&d).unwrap().count(),
            1,
            "a temporary is left"
        );
        // A folder that does not exist: an error naming the file, nothing written.
        let e = write_atomic(&d.join("no/such/out.bin"), b"x").unwrap_err();
        assert!(e.to_string().contains("out.bin"), "{e}");
        // Writing over a directory fails and leaves it (and no temporary) there.
        std::fs::create_dir(d.join("sub")).unwrap();
        assert!(write_atomic(&d.join("sub"), b"x").is_err());
        assert!(d.join("sub").is_dir());
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 2);
    }

    #[test]
    fn same_file_sees_through_spellings_and_ignores_missing_paths() {
        let d = dir("same");
        let p = d.join("a.bin");
        std::fs::write(&p, b"a").unwrap();
        let other = d.join("sub/../a.bin");
        std::fs::create_dir(d.join("sub")).unwrap();
        assert!(same_file(&p, &other));
        assert!(!same_file(&p, &d.join("b.bin")));
        let e = refuse_same_file("--output", &other, &[("--inputs", &p)]).unwrap_err();
        assert!(
            e.to_string().contains("--output") && e.to_string().contains("--inputs"),
            "{e}"
        );
        refuse_same_file("--output", &d.join("new.bin"), &[("--inputs", &p)]).unwrap();
    }

    #[test]
    fn outputs_replace_only_regular_files_and_are_checked_up_front() {
        let d = dir("outputs");
        let input = d.join("in.bin");
        std::fs::write(&input, b"in").unwrap();
        let inputs = [("--inputs", input.as_path())];
        // A new file and an existing regular file pass; the probe leaves nothing behind.
        check_output("--out", &d.join("new.bin"), &inputs).unwrap();
        std::fs::write(d.join("old.bin"), b"old").unwrap();
        check_output("--out", &d.join("old.bin"), &inputs).unwrap();
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 2);
        // The input itself, a missing folder, a directory.
        let e = check_output("--out", &input, &inputs)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--out") && e.contains("--inputs"), "{e}");
        let e = check_output("--out", &d.join("no/x.bin"), &inputs)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--out") && e.contains("does not exist"), "{e}");
        let e = check_output("--out", &d, &inputs).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        // A FIFO, directly and through a link: refused by the check and by the write, and
        // left a FIFO.
        #[cfg(unix)]
        {
            use std::os::unix::fs::FileTypeExt;
            let fifo = d.join("fifo");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status();
            if made.is_ok_and(|s| s.success()) {
                let link = d.join("link");
                std::os::unix::fs::symlink(&fifo, &link).unwrap();
                for p in [&fifo, &link] {
                    let e = check_output("--out", p, &[]).unwrap_err().to_string();
                    assert!(e.contains("a pipe") && e.contains("--out"), "{e}");
                    let e = write_atomic(p, b"x").unwrap_err().to_string();
                    assert!(e.contains("a pipe"), "{e}");
                }
                let t = std::fs::symlink_metadata(&fifo).unwrap().file_type();
                assert!(t.is_fifo());
            }
        }
        // An output folder: created, its files checked; a file in its place is refused.
        let out = d.join("run");
        check_output_dir("--out", &out, &["summary.json"], &inputs).unwrap();
        assert!(out.is_dir());
        let e = check_output_dir("--out", &input, &["summary.json"], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a folder"), "{e}");
        std::fs::write(out.join("summary.json"), b"{}").unwrap();
        let merged = out.join("summary.json");
        let e = check_output_dir("--out", &out, &["summary.json"], &[("--merge", &merged)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--merge"), "{e}");
    }

    #[test]
    fn read_regular_refuses_devices_directories_and_large_files() {
        let d = dir("read");
        let p = d.join("a.bin");
        std::fs::write(&p, [7u8; 10]).unwrap();
        assert_eq!(read_regular(&p, 10).unwrap(), [7u8; 10]);
        let e = read_regular(&p, 9).unwrap_err().to_string();
        assert!(e.contains("a.bin") && e.contains("9 bytes"), "{e}");
        let e = read_regular(&d, 100).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        #[cfg(unix)]
        {
            let e = read_regular(Path::new("/dev/zero"), 100)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("/dev/zero") && e.contains("not a regular file"),
                "{e}"
            );
        }
    }
}
