//! The IPC benchmark runs end to end on a tiny budget and writes its table as JSON: every
//! transport and payload delivers. (Its timing goals are judged by the benchmark itself, in a
//! release build with enough messages, not here.)

use std::process::Command;

#[test]
fn ipc_bench_measures_every_transport_and_payload() {
    let exe = env!("CARGO_BIN_EXE_ipc-bench");
    let json = std::env::temp_dir().join(format!("ipc-bench-{}.json", std::process::id()));
    let out = Command::new(exe)
        .args(["--messages", "60", "--rounds", "1", "--json"])
        .arg(&json)
        .output()
        .expect("run ipc-bench");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("StereoFrame p99: unix socket / iceoryx2"),
        "{stdout}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(
        rows.len(),
        13,
        "4 payloads x 3 transports + the machine floor"
    );
    for row in rows {
        assert!(row["received"].as_u64().unwrap() > 0, "{row}");
        assert!(row["p50_us"].as_f64().unwrap() > 0.0, "{row}");
    }
    let _ = std::fs::remove_file(json);
}
