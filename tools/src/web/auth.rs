//! Who may see the page and steer: the token, and the checks every request and socket pass.
//!
//! - A loopback bind needs no token, but refuses a `Host` that is a name other than
//!   `localhost` (a page on another site that rebinds its DNS name to 127.0.0.1 cannot read
//!   the view) and a WebSocket whose `Origin` is another site (it cannot steer).
//! - Any other bind needs `?token=T` on every request and socket, with the random token
//!   printed at start; it is compared in constant time.

use std::io::Read;
use std::net::IpAddr;

use anyhow::{Context, Result};

/// Who may connect.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Access {
    /// The token every request and socket must carry; `None` on a loopback bind.
    pub token: Option<String>,
    /// The page's port (the socket's `Origin` names it).
    pub http_port: u16,
}

impl Access {
    /// A fresh access rule for a server bound to `ip`, serving the page on `http_port`.
    pub fn for_bind(ip: IpAddr, http_port: u16) -> Result<Access> {
        let token = if ip.is_loopback() {
            None
        } else {
            Some(random_token()?)
        };
        Ok(Access { token, http_port })
    }

    /// Whether a request for `url` (path and query) with headers `host` and `origin` may be
    /// served; `Err` says why not.
    pub fn check(
        &self,
        url: &str,
        host: Option<&str>,
        origin: Option<&str>,
    ) -> Result<(), &'static str> {
        match &self.token {
            Some(t) => {
                let given = query_value(url, "token").ok_or("this page needs ?token=...")?;
                if !same(given.as_bytes(), t.as_bytes()) {
                    return Err("wrong token");
                }
            }
            None => {
                let host = host.ok_or("no Host header")?;
                if !loopback_host(host) {
                    return Err("Host is not a loopback address");
                }
            }
        }
        if let Some(origin) = origin {
            let ours = host.map(hostname).is_some_and(|h| {
                origin == format!("http://{h}:{}", self.http_port)
                    || (self.http_port == 80 && origin == format!("http://{h}"))
            });
            if !ours {
                return Err("the request comes from another site's page");
            }
        }
        Ok(())
    }
}

/// 128 random bits from the kernel, as 32 hex digits.
pub fn random_token() -> Result<String> {
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("/dev/urandom: cannot read a random token")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// The value of `key` in the query of `url` (`/path?a=1&key=v`), not percent-decoded (a
/// token is hex).
pub fn query_value<'a>(url: &'a str, key: &str) -> Option<&'a str> {
    let (_, query) = url.split_once('?')?;
    query
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == key)
        .map(|(_, v)| v)
}

/// `host[:port]` or `[v6]:port` without the port.
fn hostname(host: &str) -> &str {
    if host.starts_with('[') {
        host.split_once(']')
            .map_or(host, |(h, _)| &host[..h.len() + 1])
    } else {
        host.rsplit_once(':').map_or(host, |(h, _)| h)
    }
}

fn loopback_host(host: &str) -> bool {
    let h = hostname(host);
    h.eq_ignore_ascii_case("localhost")
        || h.trim_start_matches('[')
            .trim_end_matches(']')
            .parse::<IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Equality that takes as long for every pair of the same length.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_random_hex() {
        let (a, b) = (random_token().unwrap(), random_token().unwrap());
        assert_eq!(a.len(), 32);
        assert!(a.bytes().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, b);
    }

    #[test]
    fn a_token_bind_checks_the_query() {
        let a = Access {
            token: Some("abc".into()),
            http_port: 8080,
        };
        assert!(
            a.check("/?token=abc", Some("robot.local:8080"), None)
                .is_ok()
        );
        assert!(
            a.check("/ws?x=1&token=abc", Some("10.0.0.2:9000"), None)
                .is_ok()
        );
        assert!(a.check("/", Some("robot.local:8080"), None).is_err());
        assert!(
            a.check("/?token=abd", Some("robot.local:8080"), None)
                .is_err()
        );
        assert!(
            a.check("/?token=ab", Some("robot.local:8080"), None)
                .is_err()
        );
    }

    #[test]
    fn a_loopback_bind_refuses_other_names_and_other_sites() {
        let a = Access {
            token: None,
            http_port: 8080,
        };
        assert!(a.check("/", Some("127.0.0.1:8080"), None).is_ok());
        assert!(a.check("/", Some("localhost:8080"), None).is_ok());
        assert!(a.check("/", Some("[::1]:8080"), None).is_ok());
        assert!(a.check("/", Some("evil.example:8080"), None).is_err());
        assert!(a.check("/", None, None).is_err());
        let ws = Some("127.0.0.1:41234");
        assert!(a.check("/ws", ws, Some("http://127.0.0.1:8080")).is_ok());
        assert!(a.check("/ws", ws, Some("http://evil.example")).is_err());
        assert!(a.check("/ws", ws, Some("http://127.0.0.1:9999")).is_err());
    }
}
