//! `cinedrone reproduce` end to end on its smallest setting (`--smoke`: the code path of the
//! full run with tiny episode counts): the three tables with the documented keys, the report
//! naming every table, and a second run that trains and evaluates nothing.

use std::process::Command;

fn reproduce(out: &std::path::Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(["reproduce", "--out", out.to_str().unwrap(), "--smoke", "--jobs", "2"]).output().expect("binary runs");
    assert!(o.status.success(), "reproduce failed: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn reproduce_smoke_writes_the_tables_and_caches_everything() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rep");
    let first = reproduce(&out);
    assert!(first.contains("0 cached"), "{first}");
    let results: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    for table in ["table1", "table2", "table3", "oracle_gap"] {
        let rows = results[table].as_array().unwrap_or_else(|| panic!("{table} missing"));
        assert!(!rows.is_empty(), "{table} empty");
    }
    for table in ["table1", "table2", "table3"] {
        for row in results[table].as_array().unwrap() {
            for key in ["policy", "planner", "train_world", "train_route", "world", "route", "mean", "std", "seeds", "episodes", "paper"] {
                assert!(row.get(key).is_some(), "{table} row without {key}: {row}");
            }
            assert!(row["mean"].as_f64().unwrap().is_finite(), "{row}");
        }
    }
    // Table I: both planners, and the paper's trained numbers beside chomp's row.
    let t1 = results["table1"].as_array().unwrap();
    assert!(t1.iter().any(|r| r["planner"] == "direct" && r["policy"] == "trained"));
    let trained = t1.iter().find(|r| r["planner"] == "chomp" && r["policy"] == "trained" && r["world"] == "blockworld-test1").unwrap();
    assert_eq!(trained["paper"].as_f64(), Some(0.3581));
    assert_eq!(trained["train_world"], "blockworld-train");
    // Table III carries every policy of the paper's.
    let t3: Vec<&str> = results["table3"].as_array().unwrap().iter().map(|r| r["policy"].as_str().unwrap()).collect();
    for p in ["random", "bigmap/long", "bigmap/block", "neighborhood/train", "neighborhood/roam"] {
        assert!(t3.contains(&p), "{p} not in {t3:?}");
    }
    // The generalisation table: the held-out suite's 14 generated cells (and Autzen's when its
    // LiDAR file is there), the generalist and its lookahead director among the policies, the
    // oracle's share 100 %.
    let g = &results["generalisation"];
    let rows = g["rows"].as_array().unwrap();
    assert!(rows.len() >= 14, "{g}");
    let policies: Vec<&str> = g["policies"].as_array().unwrap().iter().map(|p| p.as_str().unwrap()).collect();
    assert!(policies.contains(&"generalist s1") && policies.contains(&"lookahead generalist s1") && policies.ends_with(&["random", "back", "oracle"]), "{policies:?}");
    assert_eq!(g["summaries"].as_array().unwrap().len(), 4);
    assert!(std::fs::read_to_string(out.join("report.md")).unwrap().contains("## Generalisation: the held-out suite"));
    assert!(results["meta"]["code_version"].as_str().unwrap().starts_with(env!("CARGO_PKG_VERSION")));
    assert!(!results["meta"]["commands"].as_array().unwrap().is_empty());
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    for name in ["Table I", "Table II", "Table III", "Optimality gap", "Fig. 6", "<svg", "data:image/png;base64,"] {
        assert!(html.contains(name), "index.html lacks {name}");
    }
    // The summary rows' markdown bold is HTML, not asterisks.
    assert!(html.contains("<strong>") && !html.contains("**"), "index.html shows markdown markers");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## Table I") && md.contains("## Table III"));
    // The second run finds everything in the cache.
    let second = reproduce(&out);
    assert!(second.contains("0 trainings and 0 other jobs run"), "{second}");
    let again: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(again["table1"], results["table1"]);
}
