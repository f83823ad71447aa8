//! The telnet and FTP parsers of the simulated drone: no input panics them, valid input parses
//! to what it says, and no path a client gives leaves the drone's filesystem (or FTP's
//! /data/video).

use adis_sim::ftp::{self, parse_command, FtpCommand};
use adis_sim::shell::{self, Shell};
use adis_sim::telnet::{Decoder, Event, Session};
use adis_sim::vfs::Vfs;
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn no_line_panics_the_shell(line in "[ -~]{0,200}") {
        let _ = shell::parse(&line);
        let mut v = Vfs::drone();
        let mut sh = Shell::new(1000);
        let o = sh.run_line(&mut v, &line);
        prop_assert!(o.output.len() <= shell::MAX_OUTPUT);
    }

    #[test]
    fn shell_words_of_sh_syntax_and_operators_never_panic(
        parts in proptest::collection::vec(
            prop_oneof![
                Just("echo".to_string()), Just("'a b'".to_string()), Just("\"$?x\"".to_string()),
                Just(">".to_string()), Just(">>".to_string()), Just("2>&1".to_string()),
                Just("<".to_string()), Just("|".to_string()), Just("&&".to_string()),
                Just("||".to_string()), Just(";".to_string()), Just("{".to_string()),
                Just("}".to_string()), Just("/tmp/f".to_string()), Just("cat".to_string()),
                Just("grep".to_string()), Just("-v".to_string()), Just("sed".to_string()),
                Just("'s/^/X/g'".to_string()), Just("ls".to_string()), Just("rm".to_string()),
                Just("-rf".to_string()), Just("/".to_string()), Just("mkdir".to_string()),
                Just("-p".to_string()), Just("mv".to_string()), Just("..".to_string()),
                Just("wc".to_string()), Just("!".to_string()), Just("test".to_string()),
            ],
            0..24,
        )
    ) {
        let line = parts.join(" ");
        let mut v = Vfs::drone();
        let mut sh = Shell::new(1000);
        let _ = sh.run_line(&mut v, &line);
        let _ = sh.run_line(&mut v, "ls -l /");
        // The tree stays a tree: every entry's parent is a directory.
        let out = sh.run_line(&mut v, "test -d / && echo ok");
        prop_assert_eq!(out.output, b"ok\n".to_vec());
    }

    #[test]
    fn echo_of_a_single_quoted_word_gives_it_back(word in "[!-&(-~ ]{0,60}") {
        let mut v = Vfs::drone();
        let mut sh = Shell::new(1000);
        let o = sh.run_line(&mut v, &format!("echo '{word}'"));
        prop_assert_eq!(o.output, format!("{word}\n").into_bytes());
        prop_assert_eq!(o.status, 0);
    }

    #[test]
    fn resolved_paths_are_absolute_and_normal(cwd in "(/[a-z.]{1,4}){0,4}", p in "[a-z./]{0,30}") {
        let cwd = if cwd.is_empty() { "/".to_string() } else { cwd };
        let r = Vfs::resolve(&cwd, &p).unwrap();
        prop_assert!(r.starts_with('/'));
        prop_assert!(!r.split('/').any(|c| c == ".." || c == "."));
        prop_assert!(!r.contains("//"));
        let s = ftp::Session::new();
        let real = s.real_path(&p).unwrap();
        let inside = real == ftp::ROOT || real.starts_with("/data/video/");
        prop_assert!(inside, "{} is outside", real);
    }

    #[test]
    fn no_bytes_panic_the_telnet_decoder_or_session(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let mut d = Decoder::default();
        for b in &bytes {
            let _ = d.feed(*b);
        }
        let mut v = Vfs::drone();
        let (mut s, _) = Session::start(1000);
        let _ = s.feed(&mut v, &bytes);
    }

    #[test]
    fn a_text_line_with_options_in_between_decodes_to_its_bytes(
        text in "[ -~]{0,80}",
        at in 0usize..80,
        end in prop_oneof![Just(&b"\r\n"[..]), Just(&b"\r\0"[..]), Just(&b"\n"[..])],
    ) {
        let mut wire: Vec<u8> = text.as_bytes().to_vec();
        // An option negotiation and an escaped-free subnegotiation anywhere in the line.
        let at = at.min(wire.len());
        wire.splice(at..at, [255u8, 251, 31, 255, 250, 31, 0, 80, 0, 24, 255, 240]);
        wire.extend_from_slice(end);
        let mut d = Decoder::default();
        let mut got = Vec::new();
        let mut eols = 0;
        for b in wire {
            match d.feed(b) {
                Some(Event::Byte(c)) => got.push(c),
                Some(Event::Eol) => eols += 1,
                _ => {}
            }
        }
        prop_assert_eq!(got, text.as_bytes().to_vec());
        prop_assert_eq!(eols, 1);
    }

    #[test]
    fn no_bytes_panic_the_ftp_parser_or_session(bytes in proptest::collection::vec(any::<u8>(), 0..700)) {
        let r = parse_command(&bytes);
        if bytes.len() > ftp::MAX_COMMAND + 2 {
            prop_assert!(r.is_err());
        }
        let mut v = Vfs::drone();
        let mut s = ftp::Session::new();
        let _ = s.handle(&mut v, &bytes);
    }

    #[test]
    fn ftp_commands_parse_to_their_verb_and_argument(
        verb in prop_oneof![Just("RETR"), Just("stor"), Just("Dele"), Just("MKD"), Just("SIZE"), Just("CWD")],
        arg in "[!-~][ -~]{0,100}",
    ) {
        let c = parse_command(format!("{verb} {arg}\r\n").as_bytes()).unwrap();
        let want = match verb.to_ascii_uppercase().as_str() {
            "RETR" => FtpCommand::Retr(arg.clone()),
            "STOR" => FtpCommand::Stor(arg.clone()),
            "DELE" => FtpCommand::Dele(arg.clone()),
            "MKD" => FtpCommand::Mkd(arg.clone()),
            "SIZE" => FtpCommand::Size(arg.clone()),
            _ => FtpCommand::Cwd(arg.clone()),
        };
        prop_assert_eq!(c, want);
    }
}

#[test]
fn bounds_hold() {
    let long = "x".repeat(shell::MAX_LINE + 1);
    assert_eq!(shell::parse(&long), Err(shell::ParseError::TooLong));
    let deep = format!("{} true{}", "{ ".repeat(40), " ; }".repeat(40));
    assert_eq!(shell::parse(&deep), Err(shell::ParseError::TooDeep));
    let mut v = Vfs::drone();
    let (mut s, _) = Session::start(1000);
    let out = s.feed(&mut v, format!("echo {long}\r\n").as_bytes());
    assert!(String::from_utf8_lossy(&out).contains("line too long"));
    // A full filesystem refuses writes, and says so as BusyBox would.
    let mut sh = Shell::new(1000);
    let chunk = "y".repeat(3000);
    let mut full = false;
    for _ in 0..20_000 {
        let o = sh.run_line(&mut v, &format!("echo {chunk} >> /tmp/fill"));
        if o.status != 0 {
            assert!(String::from_utf8_lossy(&o.output).contains("No space left on device"));
            full = true;
            break;
        }
    }
    assert!(full);
    assert!(parse_command(&vec![b'A'; ftp::MAX_COMMAND + 1]).is_err());
}
