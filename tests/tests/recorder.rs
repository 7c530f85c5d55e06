//! The recorder (`pp-recorder`): a simulator run recorded to MCAP and read back with PyPI's
//! `mcap` (Foxglove's own reader, `scripts/mcap_summary.py`), not with the code that wrote it;
//! a recorder killed mid-run; a disk that fills while the pipeline runs.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{bin, report_service as service, run_deployment, signal, sim_deployment, start_quiet};
use pp_runtime::ipc::Ipc;
use pp_runtime::testing::TestDeployment;
use shared_types::{Heartbeat, KeypointFrame, SafetyVerdict, ServiceId, StereoFrame};

/// What `scripts/mcap_summary.py --json` reads in the recording's files.
fn read_recording(folder: &Path) -> serde_json::Value {
    let mut files: Vec<PathBuf> = std::fs::read_dir(folder)
        .unwrap_or_else(|e| panic!("{}: {e}", folder.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no MCAP file in {}", folder.display());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(root.join(".deps/mcap-venv/bin/python"))
        .arg(root.join("scripts/mcap_summary.py"))
        .args(&files)
        .arg("--json")
        .output()
        .expect("run scripts/mcap_summary.py (scripts/setup.sh installs .deps/mcap-venv)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn count(summary: &serde_json::Value, topic: &str) -> u64 {
    summary["topics"][topic]["count"].as_u64().unwrap_or(0)
}

#[test]
fn a_recorded_simulator_run_opens_with_foxglove_schemas_and_holds_every_frame_the_report_counts() {
    let t = TestDeployment::new("rec");
    let config = sim_deployment(&t, |_| {});
    let (stdout, r) = run_deployment(&t, &config, 12);
    let rec = read_recording(&t.dir.join("recordings"));
    let files = rec["files"].as_array().unwrap();
    assert!(
        files.iter().all(|f| f["complete"] == true),
        "a recorder stopped by SIGTERM ends its files with their summary: {rec}"
    );

    // Foxglove's well-known schemas where Foxglove draws them, JSON with a schema elsewhere.
    for (topic, schema) in [
        ("/camera/left/image", "foxglove.CompressedImage"),
        ("/camera/right/image", "foxglove.CompressedImage"),
        ("/camera/left/points", "foxglove.ImageAnnotations"),
        ("/camera/right/chunk", "foxglove.ImageAnnotations"),
        ("/scene/points", "foxglove.SceneUpdate"),
        ("/scene/chunk", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransforms"),
    ] {
        let t = &rec["topics"][topic];
        assert_eq!(t["schema"], schema, "{topic}: {rec}");
        assert_eq!(t["encoding"], "protobuf", "{topic}");
    }
    for topic in [
        "/camera/frame",
        "/tracker/cycle",
        "/policy/action",
        "/robot/state",
        "/controller/command",
        "/watchdog/verdict",
        "/heartbeat",
    ] {
        let t = &rec["topics"][topic];
        assert_eq!(t["encoding"], "json", "{topic}: {rec}");
        assert_eq!(t["schema_encoding"], "jsonschema", "{topic}");
        assert!(t["count"].as_u64().unwrap() > 0, "{topic}: {rec}");
    }

    // Every frame the services say they published is in the file: the recorder started
    // first and stopped last.
    let recorder = service(&r, "recorder");
    assert_eq!(recorder["exit"], "exit 0", "{stdout}");
    assert_eq!(recorder["rejected"], 0, "no view dropped: {recorder}");
    assert_eq!(recorder["late"], 0, "no other frame dropped: {recorder}");
    let camera = service(&r, "camera")["handled"].as_u64().unwrap();
    let tracker = service(&r, "tracker")["handled"].as_u64().unwrap();
    let controller = service(&r, "controller")["handled"].as_u64().unwrap();
    assert!(camera >= 30, "{stdout}");
    assert_eq!(count(&rec, "/camera/left/image"), camera, "{rec}\n{stdout}");
    assert_eq!(count(&rec, "/camera/right/image"), camera);
    assert_eq!(count(&rec, "/camera/frame"), camera);
    assert_eq!(count(&rec, "/tracker/cycle"), tracker, "{rec}\n{stdout}");
    assert_eq!(count(&rec, "/camera/left/points"), tracker);
    assert_eq!(count(&rec, "/scene/points"), tracker);
    // The controller answers every action with one command.
    assert_eq!(count(&rec, "/policy/action"), controller, "{rec}\n{stdout}");
    assert_eq!(count(&rec, "/controller/command"), controller);
    assert_eq!(
        count(&rec, "/controller/command"),
        r["commands"]["total"].as_u64().unwrap(),
        "{}",
        r["commands"]
    );
    // 100 Hz robot state and 50 Hz verdicts over the run's seconds.
    let span_s = |topic: &str| {
        let t = &rec["topics"][topic];
        (t["last_ns"].as_u64().unwrap() - t["first_ns"].as_u64().unwrap()) as f64 / 1e9
    };
    let state_hz = count(&rec, "/robot/state") as f64 / span_s("/robot/state");
    assert!(
        (80.0..120.0).contains(&state_hz),
        "robot state at {state_hz} Hz"
    );
    let verdict_hz = count(&rec, "/watchdog/verdict") as f64 / span_s("/watchdog/verdict");
    assert!(verdict_hz >= 40.0, "verdicts at {verdict_hz} Hz");
    assert_eq!(t.leftovers(), Vec::<PathBuf>::new());
}

/// A recorder alone, its files under `folder`, written out every 200 ms.
fn recorder_only(t: &TestDeployment, folder: &Path) -> PathBuf {
    t.write_config(&format!(
        "[recorder]\nfolder = \"{}\"\nflush_ms = 200.0\nchunk_kb = 64\n",
        folder.display()
    ))
}

/// Waits for the recorder's first heartbeat: its subscribers are up.
fn wait_for_recorder(beats: &pp_runtime::ipc::FrameSubscriber<Heartbeat>) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        let mut up = false;
        beats
            .drain(|h| up |= h.service == ServiceId::Recorder as u32)
            .unwrap();
        if up {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("the recorder did not start");
}

/// Publishes a stereo frame of noise (JPEG cannot shrink it much: a disk fills fast).
fn publish_noise(out: &pp_runtime::ipc::FramePublisher<StereoFrame>, seq: u64) {
    out.publish_in_place(|f| {
        f.header.frame_seq = seq;
        f.header.cycle_id = seq;
        let now = pp_runtime::monotonic_ns();
        f.header.stamps.t_capture_ns = [now; 2];
        let mut x = seq.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        for view in f.images.iter_mut() {
            for b in view.iter_mut() {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                *b = x as u8;
            }
        }
        true
    })
    .unwrap();
}

fn verdict(seq: u64) -> SafetyVerdict {
    SafetyVerdict {
        seq,
        epoch: 1,
        t_ns: pp_runtime::monotonic_ns(),
        cycle_id: seq,
        state: shared_types::SafetyState::Run as u32,
        reason: 0,
        source: 0,
        _reserved: 0,
        mac: [0; 16],
    }
}

#[test]
fn a_recorder_killed_mid_run_leaves_its_file_readable_to_the_last_chunk() {
    let t = TestDeployment::new("reckill");
    let folder = t.dir.join("recordings");
    let config = recorder_only(&t, &folder);
    let ipc = Ipc::open(&t.deployment(), "test").unwrap();
    let beats = ipc.subscriber::<Heartbeat>().unwrap();
    let verdicts = ipc.publisher::<SafetyVerdict>().unwrap();
    let stereo = ipc.publisher::<StereoFrame>().unwrap();
    let mut recorder = start_quiet("recorder", &config);
    wait_for_recorder(&beats);

    // Three seconds of verdicts at 50 Hz and views at 6 Hz, then SIGKILL: no summary, no
    // last flush.
    let start = Instant::now();
    let mut sent = 0u64;
    while start.elapsed() < Duration::from_secs(3) {
        sent += 1;
        verdicts.publish(&verdict(sent)).unwrap();
        if sent.is_multiple_of(8) {
            publish_noise(&stereo, sent);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    recorder.kill().unwrap();
    recorder.wait().unwrap();

    let rec = read_recording(&folder);
    let file = &rec["files"][0];
    assert_eq!(
        file["complete"], false,
        "a killed writer leaves no summary: {rec}"
    );
    // Written out every 200 ms: what came more than that before the kill is in the file.
    let verdicts_read = count(&rec, "/watchdog/verdict");
    assert!(
        verdicts_read + 20 >= sent && verdicts_read <= sent,
        "{verdicts_read} of {sent} verdicts read back: {rec}"
    );
    assert!(count(&rec, "/camera/left/image") >= sent / 8 - 3, "{rec}");
    // The replay's reader takes the same file to its last whole chunk: every frame there is
    // whole (its header and both views).
    let path = folder.join(file["path"].as_str().unwrap());
    let run = pp_recorder::replay::RecordedRun::read(&path).unwrap();
    assert_eq!(
        (run.frames.len() + run.incomplete) as u64,
        count(&rec, "/camera/frame"),
        "{:?}",
        run.truncated
    );
    assert!(run.incomplete <= 1, "only the frame the kill cut");
    assert!(run.frames.len() as u64 >= sent / 8 - 4);
    drop(ipc);
}

/// A tmpfs of `size` at `at`, unmounted when dropped.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(at: &Path, size: &str) -> SmallDisk {
        std::fs::create_dir_all(at).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .output()
            .expect("run mount");
        assert!(
            out.status.success(),
            "mount a {size} tmpfs at {} (the test needs root): {}",
            at.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        SmallDisk(at.to_owned())
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_stops_the_recording_and_the_pipeline_keeps_its_verdicts() {
    let t = TestDeployment::new("recfull");
    let disk = SmallDisk::mount(&t.dir.join("disk"), "768k");
    let config = sim_deployment(&t, |table| {
        let recorder = table["recorder"].as_table_mut().unwrap();
        recorder.insert(
            "folder".into(),
            disk.0
                .join("recordings")
                .to_string_lossy()
                .into_owned()
                .into(),
        );
        recorder.insert("flush_ms".into(), 200.0.into());
        recorder.insert("chunk_kb".into(), 64.into());
    });
    let (stdout, r) = run_deployment(&t, &config, 12);

    // The recorder said Degraded on the launcher's status lines and did not fail or restart.
    let degraded = stdout
        .lines()
        .any(|l| l.contains("status | recorder") && l.contains("degraded"));
    assert!(degraded, "the recorder never reported Degraded:\n{stdout}");
    let recorder = service(&r, "recorder");
    assert_eq!(recorder["restarts"], 0, "{recorder}");
    assert_eq!(recorder["exit"], "exit 0", "{recorder}");
    assert!(
        recorder["rejected"].as_u64().unwrap() > 0,
        "views not recorded are counted: {recorder}"
    );
    // The pipeline did not notice: it ran, and nothing stopped the arm.
    let run_s = r["verdict_time_s"]["run"].as_f64().unwrap();
    assert!(
        run_s > 5.0,
        "the watchdog let the pipeline run {run_s} s\n{stdout}"
    );
    assert_eq!(
        r["verdict_time_s"]["stop"].as_f64().unwrap(),
        0.0,
        "{stdout}"
    );
    // What reached the disk reads back, to its last whole chunk.
    let rec = read_recording(&disk.0.join("recordings"));
    assert!(count(&rec, "/camera/left/image") > 0, "{rec}");
    drop(disk);
    assert!(bin("pp-recorder").exists());
}

#[test]
fn a_websocket_client_of_the_live_view_receives_the_views_and_the_points() {
    let t = TestDeployment::new("reclive");
    let folder = t.dir.join("recordings");
    // A free port of the loopback.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let config = t.write_config(&format!(
        "[recorder]\nfolder = \"{}\"\n\n[recorder.live]\nenabled = true\nport = {port}\n",
        folder.display()
    ));
    let ipc = Ipc::open(&t.deployment(), "test").unwrap();
    let beats = ipc.subscriber::<Heartbeat>().unwrap();
    let stereo = ipc.publisher::<StereoFrame>().unwrap();
    let keypoints = ipc.publisher::<KeypointFrame>().unwrap();
    let mut recorder = start_quiet("recorder", &config);
    wait_for_recorder(&beats);

    use tungstenite::client::IntoClientRequest;
    let mut request = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tungstenite::connect(request).expect("connect to the live view");
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    }
    let wanted = ["/camera/left/image", "/scene/points"];
    let mut subscribed = false;
    let mut received = [0u32; 2];
    let deadline = Instant::now() + Duration::from_secs(15);
    let mut seq = 0;
    while received.contains(&0) && Instant::now() < deadline {
        seq += 1;
        publish_noise(&stereo, seq);
        keypoints
            .publish_in_place(|k| {
                k.cycle_id = seq;
                k.object_count = 2;
                k.object_visible_mask = 0b11;
                k.stamps.t_tracked_ns = pp_runtime::monotonic_ns();
                true
            })
            .unwrap();
        loop {
            match ws.read() {
                Ok(tungstenite::Message::Text(text)) => {
                    let m: serde_json::Value = serde_json::from_str(&text).unwrap();
                    if m["op"] == "advertise" && !subscribed {
                        let subscriptions: Vec<_> = m["channels"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .filter_map(|c| {
                                let i = wanted.iter().position(|w| c["topic"] == *w)?;
                                Some(serde_json::json!({"id": i + 1, "channelId": c["id"]}))
                            })
                            .collect();
                        assert_eq!(subscriptions.len(), 2, "advertised: {m}");
                        let subscribe =
                            serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
                        ws.send(tungstenite::Message::Text(subscribe.to_string().into()))
                            .unwrap();
                        subscribed = true;
                    }
                }
                Ok(tungstenite::Message::Binary(data)) => {
                    // Message data: opcode 1, subscription id, log time, the message.
                    if data.first() == Some(&1) && data.len() > 13 {
                        let sub = u32::from_le_bytes(data[1..5].try_into().unwrap());
                        if (1..=2).contains(&sub) {
                            received[sub as usize - 1] += 1;
                        }
                    }
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    break;
                }
                Err(e) => panic!("live view: {e}"),
            }
        }
    }
    assert!(subscribed, "no channel was advertised");
    assert!(
        received.iter().all(|&n| n > 0),
        "messages received per channel {wanted:?}: {received:?}"
    );
    recorder.kill().unwrap();
    recorder.wait().unwrap();
    drop(ipc);
}

#[test]
fn recordings_at_their_cap_rotate_out_and_leave_room_for_the_stop_latch() {
    // One small disk for the recordings and the Stop latch, as a robot PC's /var/lib often is:
    // recordings kept under max_total_mb never fill it.
    let t = TestDeployment::new("reccap");
    let disk = SmallDisk::mount(&t.dir.join("disk"), "8m");
    let folder = disk.0.join("recordings");
    let config = t.write_config(&format!(
        "[recorder]\nfolder = \"{}\"\nflush_ms = 200.0\nchunk_kb = 64\nrotate_mb = 1.0\nmax_total_mb = 3.0\n",
        folder.display()
    ));
    let ipc = Ipc::open(&t.deployment(), "test").unwrap();
    let beats = ipc.subscriber::<Heartbeat>().unwrap();
    let stereo = ipc.publisher::<StereoFrame>().unwrap();
    let mut recorder = start_quiet("recorder", &config);
    wait_for_recorder(&beats);
    // About 20 MB of noise views: more than twice the disk.
    let start = Instant::now();
    let mut sent = 0u64;
    let mut removed = 0;
    while start.elapsed() < Duration::from_secs(6) {
        sent += 1;
        publish_noise(&stereo, sent);
        std::thread::sleep(Duration::from_millis(150));
        beats
            .drain(|h| {
                if h.service == ServiceId::Recorder as u32 {
                    removed = h.counters.clamped;
                }
            })
            .unwrap();
    }
    let total: u64 = std::fs::read_dir(&folder)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    signal(&recorder, libc::SIGTERM);
    assert!(recorder.wait().unwrap().success());
    assert!(removed > 0, "no recording rotated out ({sent} views sent)");
    // The cap, and the file being written past it by at most a rotation.
    assert!(
        total <= 4_200_000,
        "{total} bytes of recordings on an 8 MB disk"
    );
    // The latch has room on the same disk.
    let latch = pp_runtime::latch::StopLatch::in_dir(&disk.0.join("state"));
    latch.install("test").unwrap();
    let cause = pp_runtime::latch::StopRecord {
        reason: "StaleHeartbeat".into(),
        source: None,
        cycle_id: 1,
        unix_s: 1.0,
        by: "test".into(),
    };
    latch
        .latch(&cause)
        .expect("the Stop latched beside the recordings");
    assert!(latch.is_latched());
    drop(ipc);
    drop(disk);
}

#[test]
fn the_live_view_refuses_a_foreign_page_and_a_client_without_its_token() {
    let t = TestDeployment::new("recgate");
    let folder = t.dir.join("recordings");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let config = t.write_config(&format!(
        "[recorder]\nfolder = \"{}\"\n\n[recorder.live]\nenabled = true\nport = {port}\ntoken = \"s3cret\"\n",
        folder.display()
    ));
    let ipc = Ipc::open(&t.deployment(), "test").unwrap();
    let beats = ipc.subscriber::<Heartbeat>().unwrap();
    let mut recorder = start_quiet("recorder", &config);
    wait_for_recorder(&beats);
    use tungstenite::client::IntoClientRequest;
    let connect = |query: &str, origin: Option<&str>| {
        let mut request = format!("ws://127.0.0.1:{port}/{query}")
            .into_client_request()
            .unwrap();
        let h = request.headers_mut();
        h.insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        if let Some(o) = origin {
            h.insert("Origin", o.parse().unwrap());
        }
        tungstenite::connect(request)
    };
    let refused = |r: Result<_, tungstenite::Error>| match r {
        Err(tungstenite::Error::Http(resp)) => resp.status().as_u16(),
        Err(e) => panic!("not an HTTP refusal: {e}"),
        Ok(_) => 101,
    };
    assert_eq!(refused(connect("", None)), 403, "no token");
    assert_eq!(refused(connect("?token=wrong", None)), 403, "a wrong token");
    assert_eq!(
        refused(connect("?token=s3cret", Some("https://evil.example"))),
        403,
        "a foreign page"
    );
    // With its token, from the Foxglove web app: the server says who it is.
    let (mut ws, _) = connect("?token=s3cret", Some("https://app.foxglove.dev"))
        .expect("the token admits the client");
    let first = ws.read().expect("the server's first message");
    assert!(
        first.to_text().unwrap_or("").contains("serverInfo"),
        "{first:?}"
    );
    drop(ws);
    signal(&recorder, libc::SIGTERM);
    assert!(recorder.wait().unwrap().success());
    drop(ipc);
}
