//! deploy/nftables/robot-access.nft: only the services' user reaches the robot's address. In a
//! network namespace of its own (root, as CI runs), the robot's address is put on the
//! loopback with a listener on FCI's port; the rule, loaded twice (a reload replaces it), lets
//! the services' user connect and refuses another user and root.

use std::process::Command;

const SCRIPT: &str = r#"
set -e
ip link set lo up
ip addr add 172.16.0.2/32 dev lo
sed -e 's|^define services_user = .*|define services_user = 4242|' "$1" > "$2"
nft -f "$2"
nft -f "$2"
python3 - <<'PY'
import os, socket
srv = socket.socket()
srv.bind(("172.16.0.2", 1337))
srv.listen(4)
def connects(uid):
    pid = os.fork()
    if pid == 0:
        os.setuid(uid)
        s = socket.socket()
        s.settimeout(2)
        try:
            s.connect(("172.16.0.2", 1337))
            os._exit(0)
        except OSError:
            os._exit(1)
    return os.waitpid(pid, 0)[1] == 0
print(f"services_user={connects(4242)} other_user={connects(4343)} root={connects(0)}")
PY
"#;

#[test]
fn only_the_services_user_reaches_the_robots_address() {
    let rule = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/nftables/robot-access.nft");
    let scratch = std::env::temp_dir().join(format!("pp-robot-access-{}.nft", std::process::id()));
    let out = Command::new("unshare")
        .args(["--net", "bash", "-c", SCRIPT, "robot-access"])
        .arg(&rule)
        .arg(&scratch)
        .output()
        .expect("unshare (util-linux)");
    let _ = std::fs::remove_file(&scratch);
    let said =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the rule did not load (root and nftables, scripts/setup.sh): {said}"
    );
    assert!(
        said.contains("services_user=True other_user=False root=False"),
        "{said}"
    );
}
