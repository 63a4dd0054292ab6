//! The cache of `reproduce`: every job's output lands under `DIR/cache/KIND/SLUG-KEY`, the key
//! a SHA-256 digest of everything the output depends on — the code version (the binary's
//! own digest), the job's kind and arguments, its config file's text and the contents of
//! the input files it reads (the LiDAR file, a world file). SHA-256 rather than Rust's
//! `DefaultHasher`, whose output Rust does not promise to keep from one release to the next:
//! a cache must mean the same thing after a toolchain update.
//!
//! Also here: which binary runs the jobs: `CINEDRONE_BIN` if set; else this executable when
//! it is the cinedrone binary; else `cinedrone` on the `PATH`. (Under the Python package this
//! process is the interpreter, which cannot run the jobs.)

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};

/// Where job outputs go, and the code version they are keyed by.
pub struct Cache {
    /// `DIR/cache`.
    pub root: PathBuf,
    /// The package version and the binary's digest.
    pub version: String,
}

impl Cache {
    /// The output path of a job of `kind` with `args`, the config text `config` and the
    /// input digests `inputs` (see [`file_digest`]).
    pub fn path(&self, kind: &str, slug: &str, args: &[String], config: Option<&str>, inputs: &[String], ext: &str) -> PathBuf {
        let mut h = Sha256::new();
        // Each part is length-prefixed, so no two different lists hash alike.
        let mut part = |b: &[u8]| {
            h.update((b.len() as u64).to_le_bytes());
            h.update(b);
        };
        part(self.version.as_bytes());
        part(kind.as_bytes());
        part(&(args.len() as u64).to_le_bytes());
        for a in args {
            part(a.as_bytes());
        }
        match config {
            Some(c) => part(format!("config\0{c}").as_bytes()),
            None => part(b"no config"),
        }
        for d in inputs {
            part(d.as_bytes());
        }
        let key = hex(&h.finalize()[..8]);
        let slug: String = slug.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' }).collect();
        self.root.join(kind).join(format!("{slug}-{key}{ext}"))
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// The SHA-256 digest of a file's contents, in hex.
pub fn file_digest(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).with_context(|| format!("{}: reading", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).with_context(|| format!("{}: reading", path.display()))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

/// The digest of a world file and the rasters beside it (`NAME.world.toml` and every
/// `NAME.*` file in its directory, in name order): what an evaluation on it reads.
pub fn world_digest(world_file: &Path) -> Result<String> {
    let name = world_file.file_name().and_then(|f| f.to_str()).and_then(|f| f.strip_suffix(".world.toml")).with_context(|| format!("{}: not a NAME.world.toml file", world_file.display()))?;
    let dir = world_file.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: listing", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.file_name().and_then(|f| f.to_str()).is_some_and(|f| f.starts_with(&format!("{name}."))))
        .collect();
    files.sort();
    let mut all = String::new();
    for f in &files {
        all.push_str(&format!("{}={};", f.file_name().and_then(|f| f.to_str()).unwrap_or(""), file_digest(f)?));
    }
    Ok(hex(&Sha256::digest(all.as_bytes())))
}

/// The code version: the package version and the binary's digest (any rebuild that changes
/// the code changes it; the package version alone would not).
pub fn code_version(exe: &Path) -> Result<String> {
    Ok(format!("{}+{}", env!("CARGO_PKG_VERSION"), &file_digest(exe)?[..16]))
}

/// The cinedrone binary that runs the jobs (see the module doc).
pub fn cinedrone_binary() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("CINEDRONE_BIN").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        anyhow::ensure!(p.is_file(), "CINEDRONE_BIN={}: no such file", p.display());
        return Ok(p);
    }
    let exe = std::env::current_exe().context("locating this executable")?;
    if exe.file_stem().and_then(|s| s.to_str()) == Some("cinedrone") {
        return Ok(exe);
    }
    let exe_name = format!("cinedrone{}", std::env::consts::EXE_SUFFIX);
    if let Some(found) = std::env::var_os("PATH").into_iter().flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>()).map(|d| d.join(&exe_name)).find(|p| p.is_file()) {
        return Ok(found);
    }
    bail!("reproduce runs its jobs with the cinedrone binary, and this process ({}) is not it: install the binary (cargo install --path crates/cli) or set CINEDRONE_BIN to its path", exe.display())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_contents_and_settings_not_hasher_state() {
        let c = Cache { root: PathBuf::from("/c"), version: "0.1.0+abc".into() };
        let a = c.path("eval", "x", &["eval".into(), "--seed".into()], None, &[], ".json");
        // The same inputs give the same path in every process and release: a fixed digest.
        assert_eq!(a, c.path("eval", "x", &["eval".into(), "--seed".into()], None, &[], ".json"));
        assert_ne!(a, c.path("eval", "x", &["eval".into(), "--seed".into()], Some(""), &[], ".json"));
        assert_ne!(a, c.path("eval", "x", &["eval--seed".into()], None, &[], ".json"));
        assert_ne!(a, c.path("eval", "x", &["eval".into(), "--seed".into()], None, &["d1".into()], ".json"));
        assert_eq!(a.file_name().unwrap().to_str().unwrap().len(), "x-".len() + 16 + ".json".len());
    }

    #[test]
    fn a_world_digest_changes_with_a_raster_beside_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let toml = dir.path().join("w.world.toml");
        std::fs::write(&toml, "name = 'w'").unwrap();
        std::fs::write(dir.path().join("w.height.tif"), b"1").unwrap();
        std::fs::write(dir.path().join("other.height.tif"), b"1").unwrap();
        let before = world_digest(&toml).unwrap();
        std::fs::write(dir.path().join("other.height.tif"), b"2").unwrap();
        assert_eq!(world_digest(&toml).unwrap(), before, "another world's raster is not an input");
        std::fs::write(dir.path().join("w.height.tif"), b"2").unwrap();
        assert_ne!(world_digest(&toml).unwrap(), before);
        // SHA-256 of the empty input, the standard test vector.
        let empty = dir.path().join("empty");
        std::fs::write(&empty, b"").unwrap();
        assert_eq!(file_digest(&empty).unwrap(), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
    }
}
