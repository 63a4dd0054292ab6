//! The web apps' databases (the study's holds the participants' tokens, the rating run's the
//! raters' names) are created readable by their owner only, mode 600, and SQLite's WAL and
//! shared-memory files beside them too (issue 22, item 12).

use std::os::unix::fs::PermissionsExt;
use std::path::Path;

fn mode(p: &Path) -> u32 {
    std::fs::metadata(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).permissions().mode() & 0o777
}

#[test]
fn databases_are_created_private_to_their_owner() {
    let dir = tempfile::tempdir().unwrap();
    let ratings = dir.path().join("ratings.sqlite");
    let study = dir.path().join("study.sqlite");
    let _r = cinedrone_web::rate::db::Db::open(&ratings).unwrap();
    let _s = cinedrone_web::study::Db::open(&study).unwrap();
    for db in [&ratings, &study] {
        assert_eq!(mode(db), 0o600, "{}", db.display());
        for side in ["-wal", "-shm"] {
            let f = db.with_file_name(format!("{}{side}", db.file_name().unwrap().to_string_lossy()));
            if f.exists() {
                assert_eq!(mode(&f), 0o600, "{}", f.display());
            }
        }
    }
    // An existing database is opened as it is (its owner chose its mode).
    let shared = dir.path().join("shared.sqlite");
    std::fs::write(&shared, b"").unwrap();
    std::fs::set_permissions(&shared, std::fs::Permissions::from_mode(0o640)).unwrap();
    let _x = cinedrone_web::study::Db::open(&shared).unwrap();
    assert_eq!(mode(&shared), 0o640);
}
