//! The deployment on two hosts: perception (simulator, camera, tracker) and control (policy,
//! controller, watchdog, bridge), each with its own iceoryx2 root, `/dev/shm` and clock, joined
//! by their gateways over Zenoh with TLS and mutual authentication. The two hosts are two
//! network namespaces of this machine on a veth pair of the test's own
//! (`pp_system_tests::netns`); the perception host's `CLOCK_MONOTONIC` runs 1000 s ahead (a
//! time namespace), as a second machine's would. Root is needed: without it each test says so
//! and returns.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::{sim_deployment, wait_with_deadline};
use pp_runtime::testing::TestDeployment;
use pp_system_tests::netns::{Certificates, TwoHosts, unavailable};

const PERCEPTION: usize = 0;
const CONTROL: usize = 1;
/// How far ahead the perception host's clock is.
const OFFSET_S: u64 = 1000;
const PORT: u16 = 7447;

/// The service set as deployed: the release build (scripts/test.sh builds it).
fn release(name: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../target/release")
        .join(name);
    assert!(
        path.exists(),
        "two hosts run the release build: scripts/test.sh builds it (cargo build --release --workspace --bins)"
    );
    path
}

fn skip() -> bool {
    if let Some(why) = unavailable() {
        eprintln!("two hosts cannot be made here ({why}): test not run");
        return true;
    }
    false
}

/// The simulator's deployment as a cell of two hosts, authenticated by `certs` (`[0]` the
/// perception host's, `[1]` the control host's, each with its CA), or plain TCP without them.
fn cell(
    t: &TestDeployment,
    hosts: &TwoHosts,
    certs: Option<[&Certificates; 2]>,
    extra: impl FnOnce(&mut toml::Table),
) -> PathBuf {
    let dir = |name: &str| {
        let d = t.dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).unwrap();
        d.to_string_lossy().into_owned()
    };
    let path = |p: PathBuf| -> toml::Value { p.to_string_lossy().into_owned().into() };
    let host = |name: &str, i: usize, services: &[&str]| -> toml::Value {
        let mut h = toml::Table::new();
        h.insert(
            "services".into(),
            services
                .iter()
                .map(|s| toml::Value::from(*s))
                .collect::<Vec<_>>()
                .into(),
        );
        h.insert("address".into(), format!("{}:{PORT}", hosts.addr[i]).into());
        h.insert("iceoryx2_root".into(), dir(&format!("{name}-iox")).into());
        h.insert("shm_dir".into(), dir(&format!("{name}-shm")).into());
        h.insert(
            "state_dir".into(),
            path(t.dir.join(format!("{name}-state"))),
        );
        if let Some(c) = certs {
            h.insert("certificate".into(), path(c[i].certificate(name)));
            h.insert("private_key".into(), path(c[i].private_key(name)));
        }
        h.into()
    };
    sim_deployment(t, |table| {
        let mut hosts_table = toml::Table::new();
        hosts_table.insert(
            "perception".into(),
            host("perception", PERCEPTION, &["sim", "camera", "tracker"]),
        );
        hosts_table.insert(
            "control".into(),
            host(
                "control",
                CONTROL,
                &["watchdog", "franka-bridge", "controller", "policy"],
            ),
        );
        table.insert("hosts".into(), hosts_table.into());
        let mut gateway = toml::Table::new();
        match certs {
            // The cell's CA: the control host's.
            Some(c) => gateway.insert("ca_certificate".into(), path(c[CONTROL].ca())),
            None => gateway.insert("insecure".into(), true.into()),
        };
        gateway.insert(
            "summary_path".into(),
            path(t.dir.join("gateway-{host}.json")),
        );
        table.insert("gateway".into(), gateway.into());
        // The remote services' heartbeats, one hop late, and the gateway's own health.
        let watchdog = table["watchdog"].as_table_mut().unwrap();
        watchdog.insert(
            "services".into(),
            [
                "camera",
                "tracker",
                "policy",
                "controller",
                "franka-bridge",
                "gateway",
            ]
            .map(toml::Value::from)
            .to_vec()
            .into(),
        );
        extra(table);
    })
}

/// Where a test keeps its hosts' logs, kept after it for reading why it failed.
fn log_dir(test: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("two_hosts")
        .join(test);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `pointpolicy run --host NAME` in its namespace (the perception host under its own clock),
/// its output into `<logs>/<name>.log`, its report into `<dir>/<name>-report.json`.
fn launch(
    hosts: &TwoHosts,
    i: usize,
    name: &str,
    config: &Path,
    dir: &Path,
    logs: &Path,
    seconds: u32,
) -> Child {
    let log = std::fs::File::create(logs.join(format!("{name}.log"))).unwrap();
    let offset = (i == PERCEPTION).then_some(OFFSET_S);
    let mut c = hosts.command(i, offset, &release("pointpolicy"));
    c.args([
        "--host",
        name,
        "run",
        "--duration",
        &seconds.to_string(),
        "--config",
    ])
    .arg(config)
    .arg("--report-json")
    .arg(dir.join(format!("{name}-report.json")))
    .stdout(log.try_clone().unwrap())
    .stderr(log)
    .stdin(Stdio::null());
    c.spawn().expect("start pointpolicy in its namespace")
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap()
}

fn logs(dir: &Path) -> String {
    ["perception", "control"]
        .map(|n| {
            let text = std::fs::read_to_string(dir.join(format!("{n}.log"))).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(60).collect();
            format!(
                "== {n} ==\n{}",
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            )
        })
        .join("\n")
}

#[test]
fn the_bread_goes_on_the_plate_with_perception_and_control_on_two_hosts() {
    if skip() {
        return;
    }
    let t = TestDeployment::new("twohost");
    let hosts = TwoHosts::new("bread");
    let certs = Certificates::make(
        &t.dir.join("certs"),
        "cell-ca",
        &[("perception", &hosts.addr[0]), ("control", &hosts.addr[1])],
    );
    let config = cell(&t, &hosts, Some([&certs, &certs]), |_| {});
    let logs_at = log_dir("bread");
    let mut control = launch(&hosts, CONTROL, "control", &config, &t.dir, &logs_at, 150);
    let mut perception = launch(
        &hosts,
        PERCEPTION,
        "perception",
        &config,
        &t.dir,
        &logs_at,
        150,
    );
    // The simulator ends the perception host's run once the episode is over.
    let status = wait_with_deadline(&mut perception, Duration::from_secs(160));
    common::signal(&control, libc::SIGTERM);
    let control_status = wait_with_deadline(&mut control, Duration::from_secs(20));
    let logs = logs(&logs_at);
    assert!(
        status.success() && control_status.success(),
        "{status} {control_status}\n{logs}"
    );

    let sim = json(&t.dir.join("sim.json"));
    let episode = &sim["episodes"][0];
    assert_eq!(
        episode["success"], true,
        "the bread is not on the plate: {episode}\n{logs}"
    );

    // The control host judged the cycles on its own clock: commands reached the bridge in time.
    let report = json(&t.dir.join("control-report.json"));
    let run_s = report["verdict_time_s"]["run"].as_f64().unwrap();
    assert!(
        run_s > 5.0,
        "the watchdog let the arm run only {run_s} s: {report}\n{logs}"
    );
    let stop_s = report["verdict_time_s"]["stop"].as_f64().unwrap_or(0.0);
    assert_eq!(stop_s, 0.0, "{report}");

    // Each gateway measured the other's clock: 1000 s apart, within its uncertainty.
    for (name, sign) in [("control", 1i64), ("perception", -1i64)] {
        let g = json(&t.dir.join(format!("gateway-{name}.json")));
        let peer = &g["peers"][0];
        let offset = peer["clock_offset_ns"].as_i64().unwrap();
        let uncertainty = peer["clock_uncertainty_ns"].as_u64().unwrap() as i64;
        let error = offset - sign * OFFSET_S as i64 * 1_000_000_000;
        // The namespaces' clocks differ by exactly the offset (set by the kernel, not
        // measured), give or take the microseconds of start-up between them.
        assert!(
            error.abs() <= uncertainty + 2_000_000,
            "{name}: offset {offset} ns, error {error} ns, uncertainty {uncertainty} ns: {g}"
        );
        assert!(uncertainty < 5_000_000, "{name}: {g}");
        let published: u64 = g["inbound"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["published"].as_u64().unwrap())
            .sum();
        assert!(published > 100, "{name}: {g}");
    }
    let _ = std::fs::remove_dir_all(&t.dir);
}

/// Waits until the newest verdict a launcher's status printed (`path`, its log) is Run;
/// false past `timeout`.
fn wait_for_run(path: &Path, timeout: Duration) -> bool {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        let newest = text.lines().rev().find(|l| l.contains("| verdict "));
        if newest.is_some_and(|l| l.contains("Run (AllHealthy)")) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

#[test]
fn a_pulled_cable_holds_the_arm_within_a_cycle_and_a_verdict_and_the_link_back_resumes() {
    if skip() {
        return;
    }
    let t = TestDeployment::new("linkdown");
    let hosts = TwoHosts::new("link");
    let certs = Certificates::make(
        &t.dir.join("certs"),
        "cell-ca",
        &[("perception", &hosts.addr[0]), ("control", &hosts.addr[1])],
    );
    // A long episode, the cable pulled while the arm runs. The heartbeats keep sim.toml's
    // margin (200 ms): the gateway's own fault (a peer silent for `link_timeout_ms`) holds first.
    let config = cell(&t, &hosts, Some([&certs, &certs]), |table| {
        let sim = table["sim"].as_table_mut().unwrap();
        sim.insert("end_on_success".into(), false.into());
        sim.insert("episode_s".into(), 60.0.into());
        let launcher = table["launcher"].as_table_mut().unwrap();
        launcher.insert("status_every_ms".into(), 200.into());
    });
    let logs_at = log_dir("link");
    // Each host's run ends at its duration: the perception host's launcher is a time
    // namespace's child, which a signal to `unshare` would not reach in time. The control host
    // first: without the simulator (the simulated arm is on the perception host), its bridge
    // has no arm, and stops it.
    let mut control = launch(&hosts, CONTROL, "control", &config, &t.dir, &logs_at, 44);
    let mut perception = launch(
        &hosts,
        PERCEPTION,
        "perception",
        &config,
        &t.dir,
        &logs_at,
        48,
    );
    let control_log = logs_at.join("control.log");
    // Three pulls, each once the arm runs: (cable out, cable back) on the control host's
    // clock, which is this process's (no time namespace on it).
    let mut pulls = Vec::new();
    for _ in 0..3 {
        if !wait_for_run(&control_log, Duration::from_secs(15)) {
            break;
        }
        let down_ns = pp_runtime::monotonic_ns();
        hosts.set_link(CONTROL, false);
        std::thread::sleep(Duration::from_secs(3));
        pulls.push((down_ns, pp_runtime::monotonic_ns()));
        hosts.set_link(CONTROL, true);
        std::thread::sleep(Duration::from_secs(1));
    }
    let perception_status = wait_with_deadline(&mut perception, Duration::from_secs(60));
    let control_status = wait_with_deadline(&mut control, Duration::from_secs(30));
    let logs = logs(&logs_at);
    assert!(
        perception_status.success() && control_status.success(),
        "{logs}"
    );
    assert!(!pulls.is_empty(), "the arm never ran\n{logs}");

    let report = json(&t.dir.join("control-report.json"));
    let changes: Vec<(u64, String, String)> = report["verdict_changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            (
                v["t_ns"].as_u64().unwrap(),
                v["state"].as_str().unwrap().to_owned(),
                v["reason"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    // One control period (6 Hz) and one verdict period (50 Hz).
    let bound_ms = 1e3 / 6.0 + 1e3 / 50.0;
    let mut judged = 0;
    for (down_ns, up_ns) in pulls {
        let before = changes.iter().rev().find(|c| c.0 < down_ns);
        if before.map(|c| c.1.as_str()) != Some("Run") {
            // The arm held as the cable went (a late cycle between the status line and the
            // pull): nothing to time.
            continue;
        }
        judged += 1;
        let hold = changes
            .iter()
            .find(|c| c.0 >= down_ns && c.1 != "Run")
            .unwrap_or_else(|| panic!("no Hold after the cable went: {changes:?}\n{logs}"));
        assert_eq!(hold.1, "Hold", "{changes:?}");
        let after_ms = (hold.0 - down_ns) as f64 / 1e6;
        eprintln!(
            "link down: Hold ({}) after {after_ms:.1} ms (bound {bound_ms:.1} ms)",
            hold.2
        );
        assert!(
            after_ms <= bound_ms,
            "Hold {after_ms:.1} ms after the cable went: {changes:?}"
        );
        assert!(
            changes
                .iter()
                .all(|c| !(c.0 > down_ns && c.0 < up_ns && c.1 == "Run")),
            "a Run while the cable was out: {changes:?}"
        );
        let resumed = changes
            .iter()
            .find(|c| c.0 > up_ns && c.1 == "Run")
            .unwrap_or_else(|| panic!("no Run after the cable came back: {changes:?}\n{logs}"));
        eprintln!(
            "link up: Run after {:.0} ms",
            (resumed.0 - up_ns) as f64 / 1e6
        );
    }
    assert!(
        judged > 0,
        "the arm held at every pull: {changes:?}\n{logs}"
    );
    assert!(changes.iter().all(|c| c.1 != "Stop"), "{changes:?}");
    // Resumed without a restart. The gateway alone may have been restarted: zenoh-link-tls
    // 1.10.2 reads and writes one rustls connection from two tasks through an UnsafeCell, and
    // a link error can race there and abort the process (decision 0008). The arm held all the
    // same (asserted above); the report says so.
    for s in report["services"].as_array().unwrap() {
        if s["name"] == "gateway" && s["restarts"] != 0 {
            eprintln!("the gateway was restarted during the pulls (zenoh's TLS link): {s}");
            continue;
        }
        assert_eq!(s["restarts"], 0, "resumed without a restart: {s}");
    }
    let _ = std::fs::remove_dir_all(&t.dir);
}

#[test]
fn a_peer_of_another_layout_is_refused_by_name_and_never_decoded() {
    if skip() {
        return;
    }
    use pp_gateway::link::{KeyNames, layout_of};
    use shared_types::names::Topic;
    let t = TestDeployment::new("layout");
    let hosts = TwoHosts::new("lay");
    // Plain TCP: the peer here is not a gateway of the cell, and the question is the layout.
    let config = cell(&t, &hosts, None, |_| {});
    let logs_at = log_dir("layout");
    let mut control = launch(&hosts, CONTROL, "control", &config, &t.dir, &logs_at, 8);
    let keys = KeyNames::new(&t.name);
    let size = std::mem::size_of::<shared_types::KeypointFrame>().to_string();
    let endpoint = format!("tcp/{}:{PORT}", hosts.addr[CONTROL]);
    let ours = layout_of(Topic::Keypoints);
    // Key points of another build (its fingerprint differs), then of this one.
    for layout in [ours ^ 0x5a5a, ours] {
        let key = keys.frames("perception", Topic::Keypoints, layout);
        let o = hosts
            .command(PERCEPTION, None, &common::bin("pp-zenoh-peer"))
            .args([
                "--connect",
                &endpoint,
                "--key",
                &key,
                "--bytes",
                &size,
                "--count",
                "40",
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let status = wait_with_deadline(&mut control, Duration::from_secs(30));
    assert!(status.success(), "{}", logs(&logs_at));
    let g = json(&t.dir.join("gateway-control.json"));
    let keypoints = g["inbound"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["topic"] == "keypoints")
        .unwrap();
    assert!(g["other_layout"].as_u64().unwrap() >= 30, "{g}");
    assert_eq!(keypoints["published"], 0, "{g}");
    // The right layout passed the name check and met the next: a peer whose clock is unknown.
    assert!(keypoints["unsynchronised"].as_u64().unwrap() >= 30, "{g}");
    let log = std::fs::read_to_string(logs_at.join("control.log")).unwrap();
    let line = log
        .lines()
        .find(|l| l.contains("another layout"))
        .unwrap_or_else(|| panic!("no refusal in the log:\n{log}"));
    assert!(
        line.contains(&format!("{:016x}", ours ^ 0x5a5a)) && line.contains(&format!("{ours:016x}")),
        "the refusal names both layouts: {line}"
    );
    let _ = std::fs::remove_dir_all(&t.dir);
}

#[test]
fn a_peer_without_a_certificate_of_the_cell_is_refused() {
    if skip() {
        return;
    }
    let t = TestDeployment::new("rogue");
    let hosts = TwoHosts::new("cert");
    let addrs = [
        ("perception", hosts.addr[0].as_str()),
        ("control", hosts.addr[1].as_str()),
    ];
    let cell_ca = Certificates::make(&t.dir.join("cell"), "cell-ca", &addrs);
    // The perception host's certificate, with its name and address, signed by another CA.
    let rogue = Certificates::make(&t.dir.join("rogue"), "rogue-ca", &addrs[..1]);
    let config = cell(&t, &hosts, Some([&rogue, &cell_ca]), |_| {});
    let logs_at = log_dir("rogue");
    let mut control = launch(&hosts, CONTROL, "control", &config, &t.dir, &logs_at, 10);
    let mut perception = launch(
        &hosts,
        PERCEPTION,
        "perception",
        &config,
        &t.dir,
        &logs_at,
        10,
    );
    let c = wait_with_deadline(&mut control, Duration::from_secs(40));
    let p = wait_with_deadline(&mut perception, Duration::from_secs(40));
    let logs = logs(&logs_at);
    assert!(c.success() && p.success(), "{logs}");
    for name in ["control", "perception"] {
        let g = json(&t.dir.join(format!("gateway-{name}.json")));
        assert_eq!(
            g["peers"][0]["clock_samples"], 0,
            "{name}: a clock answer crossed: {g}"
        );
        let published: u64 = g["inbound"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["published"].as_u64().unwrap())
            .sum();
        assert_eq!(published, 0, "{name}: frames crossed: {g}");
    }
    let report = json(&t.dir.join("control-report.json"));
    assert_eq!(
        report["verdict_time_s"]["run"].as_f64().unwrap(),
        0.0,
        "{report}"
    );
    let _ = std::fs::remove_dir_all(&t.dir);
}

#[test]
fn a_certificate_of_the_cell_for_no_host_of_it_publishes_nothing() {
    if skip() {
        return;
    }
    use pp_gateway::link::{KeyNames, layout_of};
    use shared_types::names::Topic;
    let t = TestDeployment::new("intruder");
    let hosts = TwoHosts::new("acl");
    // The cell's CA signed a certificate for "intruder", at the perception host's address:
    // TLS lets it in, the access control (subjects by common name) does not.
    let addrs = [
        ("perception", hosts.addr[0].as_str()),
        ("control", hosts.addr[1].as_str()),
        ("intruder", hosts.addr[0].as_str()),
    ];
    let certs = Certificates::make(&t.dir.join("cell"), "cell-ca", &addrs);
    let config = cell(&t, &hosts, Some([&certs, &certs]), |_| {});
    let logs_at = log_dir("intruder");
    let mut control = launch(&hosts, CONTROL, "control", &config, &t.dir, &logs_at, 8);
    let key =
        KeyNames::new(&t.name).frames("perception", Topic::Keypoints, layout_of(Topic::Keypoints));
    let size = std::mem::size_of::<shared_types::KeypointFrame>().to_string();
    let endpoint = format!("tls/{}:{PORT}", hosts.addr[CONTROL]);
    let file = |p: PathBuf| p.to_string_lossy().into_owned();
    let o = hosts
        .command(PERCEPTION, None, &common::bin("pp-zenoh-peer"))
        .args([
            "--connect",
            &endpoint,
            "--key",
            &key,
            "--bytes",
            &size,
            "--count",
            "40",
            "--tls",
        ])
        .args([
            file(certs.ca()),
            file(certs.certificate("intruder")),
            file(certs.private_key("intruder")),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let status = wait_with_deadline(&mut control, Duration::from_secs(30));
    assert!(status.success(), "{}", logs(&logs_at));
    let g = json(&t.dir.join("gateway-control.json"));
    let keypoints = g["inbound"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["topic"] == "keypoints")
        .unwrap();
    // Not one frame reached the gateway: neither published nor refused there (as the same
    // frames without access control are, for want of the peer's clock: the test above).
    assert_eq!(keypoints["published"], 0, "{g}");
    assert_eq!(keypoints["unsynchronised"], 0, "{g}");
    assert_eq!(g["other_layout"], 0, "{g}");
    let _ = std::fs::remove_dir_all(&t.dir);
}
