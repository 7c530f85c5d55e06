//! `pp-zenoh-peer`: a Zenoh peer that is not a gateway, for the gateway's tests. It connects
//! to one endpoint, waits for the link, and puts `--count` payloads of `--bytes` bytes under
//! `--key`, one every `--period-ms`, each with a 16-byte attachment (as a gateway's: an epoch
//! and a send stamp). No scouting: it talks to the endpoint given, nothing else. With `--tls
//! CA CERT KEY` (PEM files) it connects over TLS with that certificate.
//!
//! ```text
//! pp-zenoh-peer --connect tcp/10.201.0.2:7447 --key pointpolicy/d/perception/keypoints/0123 --bytes 1312
//! ```

use std::time::Duration;

use zenoh::Wait;

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let need = |name: &str| {
        arg(&args, name).unwrap_or_else(|| {
            eprintln!("pp-zenoh-peer: {name} is needed");
            std::process::exit(2)
        })
    };
    let connect = need("--connect");
    let key = need("--key");
    let bytes: usize = need("--bytes").parse().expect("--bytes: a number");
    let count: u32 = arg(&args, "--count").map_or(50, |c| c.parse().expect("--count"));
    let period = Duration::from_millis(
        arg(&args, "--period-ms").map_or(20, |p| p.parse().expect("--period-ms")),
    );
    let mut config = serde_json::json!({
        "mode": "peer",
        "listen": { "endpoints": [] },
        "connect": { "endpoints": [connect] },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
    });
    if let Some(i) = args.iter().position(|a| a == "--tls") {
        let file = |k: usize| args.get(i + k).cloned().expect("--tls CA CERT KEY");
        config["transport"] = serde_json::json!({ "link": { "tls": {
            "root_ca_certificate": file(1),
            "connect_certificate": file(2),
            "connect_private_key": file(3),
            "enable_mtls": true,
        }}});
    }
    let config = zenoh::Config::from_json5(&config.to_string()).expect("zenoh config");
    let session = zenoh::open(config).wait().expect("zenoh session");
    let publisher = session.declare_publisher(key).wait().expect("publisher");
    // Time for the peer to learn of this publisher's key.
    std::thread::sleep(Duration::from_secs(1));
    let mut attachment = [0u8; 16];
    attachment[..8].copy_from_slice(&1u64.to_le_bytes());
    for _ in 0..count {
        publisher
            .put(vec![0u8; bytes])
            .attachment(attachment.to_vec())
            .wait()
            .expect("put");
        std::thread::sleep(period);
    }
    println!("sent {count}");
}
