//! One frame through iceoryx2, the way every service talks: a deployment file names the
//! deployment (and so its topics), an `Ipc` node opens them, a publisher writes a `RobotState`
//! into shared memory and a subscriber reads that same memory.
//!
//!   cargo run -p pp_examples --example publish_and_read

use pp_runtime::config::ConfigFile;
use pp_runtime::ipc::Ipc;
use shared_types::{CycleStamps, Pose, RobotMode, RobotState};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // A deployment of its own, in a scratch folder, so that it meets no running service.
    let dir = std::env::temp_dir().join(format!("pp-example-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let config = dir.join("example.toml");
    std::fs::write(
        &config,
        format!(
            "[deployment]\nname = \"example-{}\"\niceoryx2_root = \"{}\"\nstate_dir = \"{}\"\n",
            std::process::id(),
            dir.join("iceoryx2").display(),
            dir.join("state").display()
        ),
    )?;
    let deployment = ConfigFile::read(&config)?.deployment()?;
    let ipc = Ipc::open(&deployment, "example")?;
    // The topic, its payload type and its QoS all come from the frame type (shared_types).
    let subscriber = ipc.subscriber::<RobotState>()?;
    let publisher = ipc.publisher::<RobotState>()?;
    println!(
        "topic: {}",
        ipc.topic_name(shared_types::names::Topic::RobotState)
    );

    let sent = RobotState {
        seq: 1,
        epoch: 0,
        t_ns: pp_runtime::monotonic_ns(),
        ee_pose: Pose {
            position_m: [0.45, 0.0, 0.30],
            ..Pose::IDENTITY
        },
        q_rad: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        dq_rad_s: [0.0; 7],
        gripper_width_m: 0.08,
        gripper_grasped: 0,
        mode: RobotMode::Holding as u32,
        error_flags: 0,
        last_command_seq: 0,
        last_command_stamps: CycleStamps::default(),
        target_pose: Pose::IDENTITY,
        has_target: 0,
        in_control: 1,
    };
    publisher.publish(&sent)?;

    let mut received = Vec::new();
    subscriber.drain(|s| received.push(*s))?;
    println!(
        "received {} state(s): seq {:?}, end effector at {:?} m",
        received.len(),
        received.first().map(|s| s.seq),
        received.first().map(|s| s.ee_pose.position_m)
    );
    drop((publisher, subscriber, ipc));
    std::fs::remove_dir_all(&dir)?;
    if received.len() != 1 || received[0].ee_pose.position_m != sent.ee_pose.position_m {
        return Err("the subscriber did not read the published state".into());
    }
    Ok(())
}
