//! The live view's door. Foxglove's WebSocket server takes any client that reaches it, a web
//! page in the operator's browser included (a browser lets any page open a WebSocket to
//! 127.0.0.1). So the server listens on an ephemeral loopback port of its own, and this gate,
//! on the configured address, admits a client only when its upgrade request shows
//! - no `Origin` (the Foxglove desktop app, a script) or that of the loopback or of Foxglove's
//!   web app (`https://app.foxglove.dev`), and
//! - the configured token as `?token=` in its address, where `[recorder.live] token` is set;
//!
//! then relays the connection's bytes both ways. A head over 16 kB, or one not sent within
//! 5 s, is dropped.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::time::Duration;

const MAX_HEAD_BYTES: usize = 16 << 10;
const READ_TIMEOUT: Duration = Duration::from_secs(5);
/// Foxglove's web app, the one page beside the loopback that may open the live view.
const FOXGLOVE_APP: &str = "https://app.foxglove.dev";

/// Who is let through.
#[derive(Debug, Clone)]
pub struct Admission {
    pub token: Option<String>,
}

impl Admission {
    /// Why the upgrade request `head` is refused, if it is.
    pub fn refusal(&self, head: &str) -> Option<&'static str> {
        let mut lines = head.lines();
        let target = lines
            .next()
            .and_then(|l| l.split_whitespace().nth(1))
            .unwrap_or("/");
        let origin = lines.find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.trim().eq_ignore_ascii_case("origin").then(|| v.trim())
        });
        if let Some(o) = origin {
            let loopback = ["http://127.0.0.1", "http://localhost", "http://[::1]"]
                .iter()
                .any(|l| o == *l || o.starts_with(&format!("{l}:")));
            if !loopback && o != FOXGLOVE_APP {
                return Some("403 Forbidden: foreign Origin");
            }
        }
        if let Some(token) = &self.token {
            let given = target
                .split_once('?')
                .and_then(|(_, q)| q.split('&').find_map(|kv| kv.strip_prefix("token=")));
            if given != Some(token.as_str()) {
                return Some("403 Forbidden: no token");
            }
        }
        None
    }
}

/// Listens on `listener`, relaying admitted clients to the server on `inner_port` of the
/// loopback; runs until the process ends.
pub fn serve(listener: TcpListener, inner_port: u16, admission: Admission) {
    std::thread::Builder::new()
        .name("live-gate".into())
        .spawn(move || {
            for client in listener.incoming().flatten() {
                let admission = admission.clone();
                let _ = std::thread::Builder::new()
                    .name("live-client".into())
                    .spawn(move || {
                        if let Err(e) = relay(client, inner_port, &admission) {
                            tracing::debug!("live view client: {e}");
                        }
                    });
            }
        })
        .map(drop)
        .unwrap_or_else(|e| tracing::error!("the live view's gate did not start: {e}"));
}

/// Reads the request head (to its blank line) within the bounds.
fn read_head(client: &mut TcpStream) -> std::io::Result<Vec<u8>> {
    client.set_read_timeout(Some(READ_TIMEOUT))?;
    let mut head = Vec::with_capacity(1024);
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        if head.len() >= MAX_HEAD_BYTES || client.read(&mut byte)? == 0 {
            return Err(std::io::Error::other("no request head"));
        }
        head.push(byte[0]);
    }
    client.set_read_timeout(None)?;
    Ok(head)
}

fn relay(mut client: TcpStream, inner_port: u16, admission: &Admission) -> std::io::Result<()> {
    let head = read_head(&mut client)?;
    if let Some(why) = admission.refusal(&String::from_utf8_lossy(&head)) {
        write!(
            client,
            "HTTP/1.1 {why}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        )?;
        return Ok(());
    }
    let mut server = TcpStream::connect(("127.0.0.1", inner_port))?;
    server.write_all(&head)?;
    let (mut up_from, mut up_to) = (client.try_clone()?, server.try_clone()?);
    let up = std::thread::Builder::new()
        .name("live-up".into())
        .spawn(move || {
            let _ = std::io::copy(&mut up_from, &mut up_to);
            let _ = up_to.shutdown(Shutdown::Write);
        })?;
    let _ = std::io::copy(&mut server, &mut client);
    let _ = client.shutdown(Shutdown::Both);
    let _ = up.join();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn head(target: &str, origin: Option<&str>) -> String {
        let origin = origin
            .map(|o| format!("Origin: {o}\r\n"))
            .unwrap_or_default();
        format!(
            "GET {target} HTTP/1.1\r\nHost: 127.0.0.1:8765\r\n{origin}Upgrade: websocket\r\n\r\n"
        )
    }

    #[test]
    fn a_foreign_page_or_a_client_without_the_token_is_refused() {
        let open = Admission { token: None };
        assert_eq!(open.refusal(&head("/", None)), None, "the desktop app");
        assert_eq!(open.refusal(&head("/", Some(FOXGLOVE_APP))), None);
        assert_eq!(
            open.refusal(&head("/", Some("http://localhost:3000"))),
            None
        );
        assert!(
            open.refusal(&head("/", Some("https://evil.example")))
                .is_some()
        );
        assert!(
            open.refusal(&head("/", Some("http://127.0.0.1.evil.example")))
                .is_some()
        );
        let locked = Admission {
            token: Some("s3cret".into()),
        };
        assert!(locked.refusal(&head("/", None)).is_some());
        assert!(locked.refusal(&head("/?token=wrong", None)).is_some());
        assert_eq!(locked.refusal(&head("/?token=s3cret", None)), None);
    }
}
