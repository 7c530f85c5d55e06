//! A local HTTP server's door, for a page that writes files (`pp-annotate`): loopback only, and
//! a request is served only if it comes from the page itself.
//!
//! - **A token** in the address the tool prints (`?token=`); the page's first load sets it as a
//!   `SameSite=Strict` cookie, which the browser sends with the page's own requests and never
//!   with another site's.
//! - **The Host** must be the loopback address the server listens on (a DNS-rebinding page
//!   reaches 127.0.0.1 under a name of its own), and an **Origin**, where there is one, that
//!   host too.
//! - **JSON only** for a POST: a form another page submits cannot be `application/json`
//!   without a CORS preflight this server never answers.
//! - **Bounded requests**: the head at most 16 kB and 100 lines, the body 16 MB, each read
//!   within 5 s; every connection on a thread of its own (at most 16), so a slow client holds
//!   up no other.

use std::io::{BufRead, BufReader, Read};
use std::net::TcpStream;
use std::time::Duration;

/// The most a request's head (request line and headers) may hold.
pub const MAX_HEAD_BYTES: usize = 16 << 10;
pub const MAX_HEAD_LINES: usize = 100;
pub const MAX_BODY_BYTES: usize = 16 << 20;
/// A client that sends nothing for this long is dropped.
pub const READ_TIMEOUT: Duration = Duration::from_secs(5);
/// Connections served at once.
pub const MAX_CONNECTIONS: usize = 16;

const COOKIE: &str = "pp_annotate";

/// One request, as far as the server reads it.
#[derive(Debug, Clone, Default)]
pub struct Request {
    pub method: String,
    /// Without its query.
    pub path: String,
    /// `token=` of the query, if any.
    pub query_token: Option<String>,
    pub host: Option<String>,
    pub origin: Option<String>,
    pub content_type: Option<String>,
    pub cookie_token: Option<String>,
    pub body: Vec<u8>,
}

/// A refusal: status and reason.
pub type Refusal = (u16, &'static str);

/// Reads one request from `stream`, within the bounds above.
pub fn read_request(stream: &TcpStream) -> std::io::Result<Result<Request, Refusal>> {
    stream.set_read_timeout(Some(READ_TIMEOUT))?;
    parse_request(BufReader::new(stream.try_clone()?))
}

/// One line of the head, read no further than the head's bound allows (a line without its end
/// would otherwise be read, and held, whole).
fn head_line(
    reader: &mut impl BufRead,
    head_bytes: usize,
    line: &mut String,
) -> std::io::Result<usize> {
    let room = (MAX_HEAD_BYTES + 1).saturating_sub(head_bytes) as u64;
    reader.take(room).read_line(line)
}

/// Reads one request from `reader`, within the bounds above: an error where the bytes are
/// not text or end early, a refusal where they are too many.
pub fn parse_request(mut reader: impl BufRead) -> std::io::Result<Result<Request, Refusal>> {
    let mut head_bytes = 0;
    let mut line = String::new();
    head_bytes += head_line(&mut reader, head_bytes, &mut line)?;
    if head_bytes > MAX_HEAD_BYTES {
        return Ok(Err((431, "Request Header Fields Too Large")));
    }
    let mut words = line.split_whitespace();
    let method = words.next().unwrap_or("").to_owned();
    let target = words.next().unwrap_or("/");
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let mut req = Request {
        method,
        path: path.to_owned(),
        query_token: query
            .split('&')
            .find_map(|kv| kv.strip_prefix("token="))
            .map(str::to_owned),
        ..Request::default()
    };
    let mut length = 0usize;
    for n in 0.. {
        let mut h = String::new();
        let read = head_line(&mut reader, head_bytes, &mut h)?;
        head_bytes += read;
        if head_bytes > MAX_HEAD_BYTES || n >= MAX_HEAD_LINES {
            return Ok(Err((431, "Request Header Fields Too Large")));
        }
        if read == 0 || h == "\r\n" || h == "\n" {
            break;
        }
        let Some((k, v)) = h.split_once(':') else {
            continue;
        };
        let v = v.trim().to_owned();
        match k.trim().to_ascii_lowercase().as_str() {
            "content-length" => length = v.parse().unwrap_or(usize::MAX),
            "host" => req.host = Some(v),
            "origin" => req.origin = Some(v),
            "content-type" => req.content_type = Some(v),
            "cookie" => {
                req.cookie_token = v
                    .split(';')
                    .find_map(|c| c.trim().strip_prefix(&format!("{COOKIE}=")))
                    .map(str::to_owned)
            }
            _ => {}
        }
    }
    if length > MAX_BODY_BYTES {
        return Ok(Err((413, "Content Too Large")));
    }
    req.body = vec![0u8; length];
    reader.read_exact(&mut req.body)?;
    Ok(Ok(req))
}

/// Who may be served: the page of this server, with its token.
#[derive(Debug, Clone)]
pub struct Door {
    pub token: String,
    pub port: u16,
}

impl Door {
    /// A door with a fresh random token (128 bits, from the kernel).
    pub fn new(port: u16) -> std::io::Result<Door> {
        let mut bytes = [0u8; 16];
        std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
        Ok(Door {
            token: bytes.iter().map(|b| format!("{b:02x}")).collect(),
            port,
        })
    }

    /// The address to print: the page with its token.
    pub fn address(&self) -> String {
        format!("http://127.0.0.1:{}/?token={}", self.port, self.token)
    }

    fn own_host(&self, host: &str) -> bool {
        let p = self.port;
        [
            format!("127.0.0.1:{p}"),
            format!("localhost:{p}"),
            format!("[::1]:{p}"),
        ]
        .iter()
        .any(|h| h.eq_ignore_ascii_case(host))
    }

    /// Whether `req` may be served; the refusal where not.
    pub fn admit(&self, req: &Request) -> Result<(), Refusal> {
        if !req.host.as_deref().is_some_and(|h| self.own_host(h)) {
            return Err((403, "Forbidden: foreign Host"));
        }
        if let Some(o) = &req.origin {
            let host = o.strip_prefix("http://").unwrap_or("");
            if !self.own_host(host) {
                return Err((403, "Forbidden: foreign Origin"));
            }
        }
        let token = req.query_token.as_deref().or(req.cookie_token.as_deref());
        if token != Some(self.token.as_str()) {
            return Err((403, "Forbidden: no token"));
        }
        if req.method == "POST"
            && !req
                .content_type
                .as_deref()
                .is_some_and(|t| t.starts_with("application/json"))
        {
            return Err((415, "Unsupported Media Type: JSON only"));
        }
        Ok(())
    }

    /// The header that keeps the token for the page's own requests, where the request brought
    /// it in its query.
    pub fn cookie_for(&self, req: &Request) -> Option<String> {
        req.query_token.as_ref().map(|_| {
            format!(
                "Set-Cookie: {COOKIE}={}; SameSite=Strict; HttpOnly; Path=/\r\n",
                self.token
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn door() -> Door {
        Door {
            token: "abc".into(),
            port: 8123,
        }
    }

    fn request(method: &str) -> Request {
        Request {
            method: method.into(),
            path: "/api/save".into(),
            host: Some("127.0.0.1:8123".into()),
            cookie_token: Some("abc".into()),
            content_type: Some("application/json".into()),
            ..Request::default()
        }
    }

    #[test]
    fn only_the_pages_own_requests_are_admitted() {
        let d = door();
        assert_eq!(d.admit(&request("POST")), Ok(()));
        let rebinding = Request {
            host: Some("evil.example:8123".into()),
            ..request("POST")
        };
        assert_eq!(d.admit(&rebinding).unwrap_err().0, 403);
        let foreign = Request {
            origin: Some("http://evil.example".into()),
            ..request("POST")
        };
        assert_eq!(
            d.admit(&foreign).unwrap_err().1,
            "Forbidden: foreign Origin"
        );
        let own = Request {
            origin: Some("http://localhost:8123".into()),
            ..request("POST")
        };
        assert_eq!(d.admit(&own), Ok(()));
        let form = Request {
            content_type: Some("application/x-www-form-urlencoded".into()),
            ..request("POST")
        };
        assert_eq!(d.admit(&form).unwrap_err().0, 415);
        let tokenless = Request {
            cookie_token: None,
            ..request("GET")
        };
        assert_eq!(d.admit(&tokenless).unwrap_err().1, "Forbidden: no token");
        let wrong = Request {
            cookie_token: Some("abd".into()),
            ..request("GET")
        };
        assert!(d.admit(&wrong).is_err());
    }
}
