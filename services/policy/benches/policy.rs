//! The learned policy's latency per cycle, as the service runs it: the observation joins the
//! history, the tokens are built, ONNX Runtime runs the model (one thread), the chunk is
//! de-normalised and ensembled, back-tracked to a pose, and the ActionFrame is published through
//! iceoryx2. The peer in the same run: PyTorch's eager forward of the same model at batch 1 (the
//! forward alone, one thread; training/bench_torch.py), which is what a Python policy loop pays
//! before any of the rest.
//!
//!   cargo bench -p pp_policy --bench policy [-- --model models/bread_on_plate/bread_on_plate.onnx --cycles 2000]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use pp_geometry::npz::read_npz;
use pp_policy::act_on;
use pp_policy::onnx::{OnnxPolicy, OnnxPolicyConfig};
use pp_runtime::ipc::Ipc;
use pp_runtime::onnx::ExecutionProvider;
use pp_runtime::testing::TestDeployment;
use shared_types::{ActionFrame, KeypointFrame, TrackingStatus};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .cloned()
}

fn stats(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99), v[v.len() - 1])
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = arg(&args, "--model")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo.join("models/bread_on_plate/bread_on_plate.onnx"));
    let cycles: usize = arg(&args, "--cycles")
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000);
    let card: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.with_extension("card.json"))?)?;
    let n = card["object_points"].as_array().map_or(0, |a| a.len());
    let mut policy = OnnxPolicy::load(&OnnxPolicyConfig {
        model: model.clone(),
        object_points: n as u32,
        task: None,
        threads: 1,
        execution_provider: ExecutionProvider::Cpu,
        reset_position_m: [0.45, 0.0, 0.30],
    })?;
    let fx = read_npz(&std::fs::read(model.with_extension("parity.npz"))?)?;
    let frames = fx["frames_robot"].shape[0];

    let deployment = TestDeployment::new("policybench");
    let ipc = Ipc::open(&deployment.deployment(), "bench")?;
    let out = ipc.publisher::<ActionFrame>()?;
    let _sub = ipc.subscriber::<ActionFrame>()?;
    // SAFETY: KeypointFrame is plain data: all zeros is a valid value.
    let mut obs: KeypointFrame = unsafe { std::mem::zeroed() };
    obs.object_count = n as u32;
    obs.tracking = TrackingStatus::Ok as u32;
    let mut times = Vec::with_capacity(cycles);
    for cycle in 0..cycles + 50 {
        let k = cycle % frames;
        for p in 0..9 {
            for a in 0..3 {
                obs.robot_points_m[p][a] = fx["frames_robot"].data[(k * 9 + p) * 3 + a];
            }
        }
        for p in 0..n {
            for a in 0..3 {
                obs.object_points_m[p][a] = fx["frames_objects"].data[(k * n + p) * 3 + a];
            }
        }
        obs.cycle_id = cycle as u64 + 1;
        let t0 = Instant::now();
        let mut ok = true;
        out.publish_in_place(|action| {
            ok = act_on(&mut policy, &obs, action).is_ok();
            ok
        })?;
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        assert!(ok, "cycle {cycle} faulted");
        if cycle >= 50 {
            times.push(dt);
        }
    }
    let (p50, p99, max) = stats(times);
    let torch =
        Command::new(std::env::var("TORCH_PYTHON").unwrap_or_else(|_| "/usr/bin/python3".into()))
            .arg(repo.join("training/bench_torch.py"))
            .arg(&model)
            .arg(cycles.to_string())
            .output()?;
    if !torch.status.success() {
        return Err(format!("bench_torch.py: {}", String::from_utf8_lossy(&torch.stderr)).into());
    }
    let t: serde_json::Value = serde_json::from_slice(&torch.stdout)?;
    let (t50, t99, tmax) = (
        t["p50_ms"].as_f64().unwrap_or(f64::NAN),
        t["p99_ms"].as_f64().unwrap_or(f64::NAN),
        t["max_ms"].as_f64().unwrap_or(f64::NAN),
    );
    println!(
        "policy latency per cycle, {} ({} tokens, {} parameters), {cycles} cycles, one thread",
        card["task"].as_str().unwrap_or("?"),
        card["tokens"],
        card["network"]["parameters"]
    );
    println!("what                                            p50 ms    p99 ms    max ms");
    println!(
        "pp-policy onnx (history .. ActionFrame published) {p50:>7.3}   {p99:>7.3}   {max:>7.3}"
    );
    println!(
        "PyTorch eager forward, batch 1 (peer)            {t50:>7.3}   {t99:>7.3}   {tmax:>7.3}"
    );
    println!(
        "ratio (PyTorch / pp-policy)                      {:>7.1}x  {:>7.1}x",
        t50 / p50,
        t99 / p99
    );
    Ok(())
}
