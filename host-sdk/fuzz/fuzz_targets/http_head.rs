//! No bytes panic the HTTP request reader of the dashboard and the camera node
//! (`adis::http`), fed whole or cut in two anywhere; what it accepts is within the limits
//! (a method of capitals, a path from `/`, a body of at most `MAX_BODY` bytes, the head
//! within `MAX_HEAD`), and the Host allow-list answers any Host it carries, passing only the
//! server's own port.
#![no_main]
use adis::http::{parse_head, HostAllow, RequestReader, MAX_BODY, MAX_HEAD};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&cut, bytes)) = data.split_first() else {
        return;
    };
    let _ = parse_head(bytes);
    let cut = usize::from(cut).min(bytes.len());
    let (a, b) = bytes.split_at(cut);
    let mut r = RequestReader::new();
    let req = match r.feed(a) {
        Ok(Some(req)) => Some(req),
        Ok(None) => r.feed(b).ok().flatten(),
        Err(e) => {
            assert!((400..600).contains(&e.status) && !e.reason.is_empty());
            None
        }
    };
    let Some(req) = req else {
        let _ = r.incomplete(true);
        let _ = r.incomplete(false);
        return;
    };
    assert!(!req.method.is_empty() && req.method.bytes().all(|c| c.is_ascii_uppercase()));
    assert!(req.path.starts_with('/'));
    assert!(req.body.len() <= MAX_BODY);
    let head_end = bytes
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an accepted request has a blank line");
    assert!(head_end <= MAX_HEAD + 4);
    let _ = req.cross_origin();
    let _ = req.is_json();
    let allow = HostAllow::new(8750, &["cam.lab".to_string()]);
    let local = std::net::IpAddr::from([10, 0, 0, 1]);
    if allow.check(req.host.as_deref(), local).is_ok() {
        // The port, however written (leading zeros are digits too), is the server's.
        let host = req.host.as_deref().unwrap_or("");
        let port = host
            .trim()
            .rsplit(':')
            .next()
            .and_then(|p| p.parse::<u16>().ok());
        assert_eq!(port, Some(8750), "{host:?}");
    }
});
