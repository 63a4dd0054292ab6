//! The set-up's build contract: the README's first command builds the binary alone
//! (`cargo run --release -p cinedrone`), its second the whole workspace's tests, then the
//! Python extension. Cargo reuses a compiled dependency only where its features are the same,
//! so every dependency of the binary and of the extension must have, in the test build, the
//! features it has in theirs. Where one differs, burn and everything above it compile a second
//! time (it once cost a fresh clone 90 s, from one `default` feature of regex).

use std::collections::BTreeSet;
use std::process::Command;

/// Every package with its features (`name version [features]`) that a build of `args` compiles.
fn units(args: &[&str]) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let out = Command::new(cargo).current_dir(root).args(["tree", "--offline", "--prefix", "none", "--format", "{p} [{f}]"]).args(args).output().expect("cargo runs");
    assert!(out.status.success(), "cargo tree {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    // `(*)` marks a package printed before; the workspace's own packages carry their paths.
    String::from_utf8_lossy(&out.stdout).lines().map(|l| l.trim_end_matches(" (*)").to_string()).filter(|l| !l.is_empty()).collect()
}

#[test]
fn the_test_build_and_the_extension_reuse_the_binarys_dependencies() {
    let tests = units(&["--workspace", "--edges", "normal,build,dev"]);
    for package in ["cinedrone", "cinedrone-python"] {
        let own = units(&["--package", package, "--edges", "normal,build"]);
        assert!(own.len() > 100, "{package}: only {} packages listed", own.len());
        // The CLI's library is the one unit built twice by design: the extension leaves out
        // its servers, MAVLink side and importers.
        let differ: Vec<&String> = own.iter().filter(|u| !tests.contains(*u) && !u.contains("/crates/cli)") && !u.contains("/python)")).collect();
        assert!(differ.is_empty(), "compiled with other features in the workspace's test build than in `-p {package}`'s: {differ:#?}");
    }
}
