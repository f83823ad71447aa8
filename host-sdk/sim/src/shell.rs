//! The simulated drone's root shell: a small BusyBox-ash-like interpreter over the drone's
//! in-memory filesystem ([`crate::vfs::Vfs`]), sans-IO (a line in, the terminal's bytes out).
//!
//! It never runs a host program: every command is one of the applets below, implemented here
//! on the [`Vfs`]. The grammar is the part of POSIX sh that scripts driving a drone use: words
//! with `'…'`, `"…"` and `\` quoting, `$?` and a few variables, `;`, `&` (runs in the
//! foreground: a simulation has no job control), `&&`, `||`, `|`, `!`, `{ …; }` groups,
//! redirections `>`, `>>`, `<`, `N>`, `N>&M`, and `#` comments. No globbing, no loops, no
//! functions. Lines ([`MAX_LINE`]), words ([`MAX_WORDS`]), nesting ([`MAX_DEPTH`]) and the
//! output of one line ([`MAX_OUTPUT`]) are bounded.
//!
//! Applets: `cat cd chmod cp echo exit false grep help kill ls mkdir mount mv pidof ps pwd rm
//! sed sleep sync test [ touch true uname umount wc`, with the options `chroot-image/install.sh`
//! and interactive use need (docs/protocol/sim.md lists them).

use crate::vfs::{Node, Vfs, VfsError};

/// A command line's length, at most (bytes).
pub const MAX_LINE: usize = 4096;
/// Tokens of one line, at most.
pub const MAX_WORDS: usize = 512;
/// Nesting of `{ }` groups, at most.
pub const MAX_DEPTH: usize = 16;
/// Output of one command line, at most (bytes; the rest is dropped).
pub const MAX_OUTPUT: usize = 1 << 20;

/// The prompt of the drone's root shell (BusyBox ash, PS1 unset, uid 0).
pub const PROMPT: &str = "# ";

/// What BusyBox 1.14's ash prints when telnetd starts it as a login-less shell.
pub const BANNER: &str =
    "\n\nBusyBox v1.14.0 () built-in shell (ash)\nEnter 'help' for a list of built-in commands.\n\n";

/// Why a command line does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ParseError {
    /// Longer than [`MAX_LINE`].
    #[error("line too long (at most {MAX_LINE} bytes)")]
    TooLong,
    /// More than [`MAX_WORDS`] tokens.
    #[error("too many words (at most {MAX_WORDS})")]
    TooManyWords,
    /// Deeper than [`MAX_DEPTH`].
    #[error("groups nested too deep (at most {MAX_DEPTH})")]
    TooDeep,
    /// A quote not closed on the line.
    #[error("unterminated quoted string")]
    Unterminated,
    /// A token where the grammar does not allow it.
    #[error("syntax error: unexpected {0}")]
    Unexpected(String),
}

/// A piece of a word.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Part {
    /// Literal text.
    Lit(String),
    /// `$NAME` or `$?`.
    Var(String),
}

/// A word: its pieces, and whether any of it was quoted (a quoted `{` is no group).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Word {
    /// The pieces, in order.
    pub parts: Vec<Part>,
    /// Any quoting in it.
    pub quoted: bool,
}

impl Word {
    fn literal(&self) -> Option<&str> {
        match self.parts.as_slice() {
            [Part::Lit(s)] if !self.quoted => Some(s),
            _ => None,
        }
    }
}

/// Where a redirection points.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RedirKind {
    /// `>FILE` (truncate).
    Out(Word),
    /// `>>FILE`.
    Append(Word),
    /// `<FILE`.
    In(Word),
    /// `>&M`.
    Dup(u8),
}

/// One redirection of a command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Redir {
    /// The descriptor it changes.
    pub fd: u8,
    /// What it points at.
    pub kind: RedirKind,
}

/// A command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// Words and redirections.
    Simple(Vec<Word>, Vec<Redir>),
    /// `{ list; }` and its redirections.
    Group(List, Vec<Redir>),
}

/// Commands joined by `|`, maybe negated by `!`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pipeline {
    /// `!`.
    pub negate: bool,
    /// At least one.
    pub commands: Vec<Command>,
}

/// `&&` (true) or `||` (false), and the pipeline after it.
pub type AndOrTail = (bool, Pipeline);

/// A list: and-or chains separated by `;`, `&` or newlines.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct List(pub Vec<(Pipeline, Vec<AndOrTail>)>);

#[derive(Debug, Clone, PartialEq, Eq)]
enum Tok {
    Word(Word),
    Op(&'static str),
    Redir(u8, &'static str),
}

fn lex(line: &str) -> Result<Vec<Tok>, ParseError> {
    if line.len() > MAX_LINE {
        return Err(ParseError::TooLong);
    }
    let mut toks = Vec::new();
    let mut cur = Word::default();
    let mut lit = String::new();
    let mut in_word = false;
    let mut chars = line.chars().peekable();
    fn flush_lit(cur: &mut Word, lit: &mut String) {
        if !lit.is_empty() {
            cur.parts.push(Part::Lit(std::mem::take(lit)));
        }
    }
    fn end_word(toks: &mut Vec<Tok>, cur: &mut Word, lit: &mut String, in_word: &mut bool) {
        flush_lit(cur, lit);
        if *in_word {
            if cur.parts.is_empty() {
                cur.parts.push(Part::Lit(String::new()));
            }
            toks.push(Tok::Word(std::mem::take(cur)));
        }
        *in_word = false;
    }
    fn var(chars: &mut std::iter::Peekable<std::str::Chars<'_>>) -> Option<String> {
        match chars.peek() {
            Some(&c) if c == '?' || c == '$' || c == '#' || c.is_ascii_digit() => {
                chars.next();
                Some(c.to_string())
            }
            Some(&'{') => {
                chars.next();
                let mut n = String::new();
                for c in chars.by_ref() {
                    if c == '}' {
                        return Some(n);
                    }
                    n.push(c);
                }
                Some(n)
            }
            Some(&c) if c.is_ascii_alphabetic() || c == '_' => {
                let mut n = String::new();
                while let Some(&c) = chars.peek() {
                    if c.is_ascii_alphanumeric() || c == '_' {
                        n.push(c);
                        chars.next();
                    } else {
                        break;
                    }
                }
                Some(n)
            }
            _ => None,
        }
    }
    while let Some(c) = chars.next() {
        if toks.len() > MAX_WORDS {
            return Err(ParseError::TooManyWords);
        }
        match c {
            ' ' | '\t' | '\r' => end_word(&mut toks, &mut cur, &mut lit, &mut in_word),
            '#' if !in_word => {
                // A comment, to the end of the line (a newline is a separator).
                while chars.peek().is_some_and(|c| *c != '\n') {
                    chars.next();
                }
            }
            '\'' => {
                in_word = true;
                cur.quoted = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(c) => lit.push(c),
                        None => return Err(ParseError::Unterminated),
                    }
                }
            }
            '"' => {
                in_word = true;
                cur.quoted = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(c @ ('"' | '\\' | '$' | '`')) => lit.push(c),
                            Some(c) => {
                                lit.push('\\');
                                lit.push(c);
                            }
                            None => return Err(ParseError::Unterminated),
                        },
                        Some('$') => match var(&mut chars) {
                            Some(n) => {
                                flush_lit(&mut cur, &mut lit);
                                cur.parts.push(Part::Var(n));
                            }
                            None => lit.push('$'),
                        },
                        Some(c) => lit.push(c),
                        None => return Err(ParseError::Unterminated),
                    }
                }
            }
            '\\' => {
                in_word = true;
                cur.quoted = true;
                if let Some(c) = chars.next() {
                    lit.push(c);
                }
            }
            '$' => {
                in_word = true;
                match var(&mut chars) {
                    Some(n) => {
                        flush_lit(&mut cur, &mut lit);
                        cur.parts.push(Part::Var(n));
                    }
                    None => lit.push('$'),
                }
            }
            '\n' => {
                end_word(&mut toks, &mut cur, &mut lit, &mut in_word);
                // A newline separates like ";", but may follow one (or start the line).
                if !matches!(
                    toks.last(),
                    None | Some(Tok::Op(";" | "&" | "&&" | "||" | "|"))
                ) {
                    toks.push(Tok::Op(";"));
                }
            }
            ';' | '&' | '|' => {
                end_word(&mut toks, &mut cur, &mut lit, &mut in_word);
                let op = match (c, chars.peek()) {
                    ('&', Some('&')) => {
                        chars.next();
                        "&&"
                    }
                    ('|', Some('|')) => {
                        chars.next();
                        "||"
                    }
                    ('&', _) => "&",
                    ('|', _) => "|",
                    _ => ";",
                };
                toks.push(Tok::Op(op));
            }
            '>' | '<' => {
                // A word of digits right before the operator is its descriptor.
                let fd = if in_word && cur.parts.is_empty() && !cur.quoted && !lit.is_empty() {
                    lit.parse::<u8>().ok().filter(|d| *d <= 9)
                } else {
                    None
                };
                if fd.is_some() {
                    lit.clear();
                    in_word = false;
                    cur = Word::default();
                } else {
                    end_word(&mut toks, &mut cur, &mut lit, &mut in_word);
                }
                let op = match (c, chars.peek()) {
                    ('>', Some('>')) => {
                        chars.next();
                        ">>"
                    }
                    ('>', Some('&')) => {
                        chars.next();
                        ">&"
                    }
                    ('<', Some('&')) => {
                        chars.next();
                        ">&"
                    }
                    ('>', _) => ">",
                    _ => "<",
                };
                let default = if c == '<' { 0 } else { 1 };
                toks.push(Tok::Redir(fd.unwrap_or(default), op));
            }
            c => {
                in_word = true;
                lit.push(c);
            }
        }
    }
    end_word(&mut toks, &mut cur, &mut lit, &mut in_word);
    if toks.len() > MAX_WORDS {
        return Err(ParseError::TooManyWords);
    }
    Ok(toks)
}

struct Parser {
    toks: Vec<Tok>,
    at: usize,
}

fn describe(t: Option<&Tok>) -> String {
    match t {
        None => "end of line".into(),
        Some(Tok::Op(o)) => format!("\"{o}\""),
        Some(Tok::Redir(_, o)) => format!("\"{o}\""),
        Some(Tok::Word(w)) => format!(
            "word \"{}\"",
            w.parts
                .iter()
                .map(|p| match p {
                    Part::Lit(s) => s.clone(),
                    Part::Var(v) => format!("${v}"),
                })
                .collect::<String>()
        ),
    }
}

impl Parser {
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.at)
    }
    fn is_word(&self, s: &str) -> bool {
        matches!(self.peek(), Some(Tok::Word(w)) if w.literal() == Some(s))
    }
    fn next(&mut self) -> Option<Tok> {
        let t = self.toks.get(self.at).cloned();
        self.at += 1;
        t
    }

    fn list(&mut self, depth: usize, in_group: bool) -> Result<List, ParseError> {
        if depth > MAX_DEPTH {
            return Err(ParseError::TooDeep);
        }
        let mut items = Vec::new();
        loop {
            if matches!(self.peek(), Some(Tok::Op(";"))) && items.is_empty() {
                // sh rejects a leading ";" (an empty line is fine).
                return Err(ParseError::Unexpected("\";\"".into()));
            }
            if self.peek().is_none() || (in_group && self.is_word("}")) {
                break;
            }
            let first = self.pipeline(depth)?;
            let mut rest = Vec::new();
            loop {
                match self.peek() {
                    Some(Tok::Op("&&")) => {
                        self.next();
                        rest.push((true, self.pipeline(depth)?));
                    }
                    Some(Tok::Op("||")) => {
                        self.next();
                        rest.push((false, self.pipeline(depth)?));
                    }
                    _ => break,
                }
            }
            items.push((first, rest));
            match self.peek() {
                Some(Tok::Op(";" | "&")) => {
                    self.next();
                }
                None => break,
                _ if in_group && self.is_word("}") => break,
                t => return Err(ParseError::Unexpected(describe(t))),
            }
        }
        Ok(List(items))
    }

    fn pipeline(&mut self, depth: usize) -> Result<Pipeline, ParseError> {
        let negate = self.is_word("!");
        if negate {
            self.next();
        }
        let mut commands = vec![self.command(depth)?];
        while matches!(self.peek(), Some(Tok::Op("|"))) {
            self.next();
            commands.push(self.command(depth)?);
        }
        Ok(Pipeline { negate, commands })
    }

    fn redir(&mut self, fd: u8, op: &'static str) -> Result<Redir, ParseError> {
        let target = match self.next() {
            Some(Tok::Word(w)) => w,
            t => return Err(ParseError::Unexpected(describe(t.as_ref()))),
        };
        let kind = match op {
            ">" => RedirKind::Out(target),
            ">>" => RedirKind::Append(target),
            "<" => RedirKind::In(target),
            _ => match target.literal().and_then(|s| s.parse::<u8>().ok()) {
                Some(m) if m <= 9 => RedirKind::Dup(m),
                _ => RedirKind::Out(target),
            },
        };
        Ok(Redir { fd, kind })
    }

    fn command(&mut self, depth: usize) -> Result<Command, ParseError> {
        if self.is_word("{") {
            self.next();
            let list = self.list(depth + 1, true)?;
            if list.0.is_empty() || !self.is_word("}") {
                return Err(ParseError::Unexpected(describe(self.peek())));
            }
            self.next();
            let mut redirs = Vec::new();
            while let Some(Tok::Redir(fd, op)) = self.peek().cloned() {
                self.next();
                redirs.push(self.redir(fd, op)?);
            }
            return Ok(Command::Group(list, redirs));
        }
        let mut words = Vec::new();
        let mut redirs = Vec::new();
        loop {
            match self.peek().cloned() {
                Some(Tok::Word(w)) => {
                    if words.is_empty() && w.literal() == Some("}") {
                        break;
                    }
                    self.next();
                    words.push(w);
                }
                Some(Tok::Redir(fd, op)) => {
                    self.next();
                    redirs.push(self.redir(fd, op)?);
                }
                _ => break,
            }
        }
        if words.is_empty() && redirs.is_empty() {
            return Err(ParseError::Unexpected(describe(self.peek())));
        }
        Ok(Command::Simple(words, redirs))
    }
}

/// Parses one command line (an empty or comment-only line is an empty list).
pub fn parse(line: &str) -> Result<List, ParseError> {
    let toks = lex(line)?;
    let mut p = Parser { toks, at: 0 };
    let list = p.list(0, false)?;
    if p.peek().is_some() {
        return Err(ParseError::Unexpected(describe(p.peek())));
    }
    Ok(list)
}

/// The output of a command: chunks for descriptors 1 and 2, in order, bounded.
#[derive(Debug, Default)]
struct Sink {
    chunks: Vec<(u8, Vec<u8>)>,
    bytes: usize,
}

impl Sink {
    fn put(&mut self, fd: u8, b: &[u8]) {
        let room = MAX_OUTPUT.saturating_sub(self.bytes);
        let b = b.get(..b.len().min(room)).unwrap_or(&[]);
        if b.is_empty() {
            return;
        }
        self.bytes += b.len();
        match self.chunks.last_mut() {
            Some((f, v)) if *f == fd => v.extend_from_slice(b),
            _ => self.chunks.push((fd, b.to_vec())),
        }
    }
    fn out(&mut self, s: &str) {
        self.put(1, s.as_bytes());
    }
    fn err(&mut self, s: &str) {
        self.put(2, s.as_bytes());
    }
    fn stdout(&self) -> Vec<u8> {
        self.chunks
            .iter()
            .filter(|(f, _)| *f == 1)
            .flat_map(|(_, v)| v.iter().copied())
            .collect()
    }
}

/// What a command line did.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Outcome {
    /// What the terminal shows (descriptors 1 and 2 interleaved, `\n` line ends).
    pub output: Vec<u8>,
    /// The exit status of the last command.
    pub status: i32,
    /// `exit` ran: the session ends.
    pub exit: bool,
}

/// The process table `ps` shows (BusyBox 1.14's format; the drone's stock processes).
pub const PROCESSES: &[(u32, &str, u32, &str, &str)] = &[
    (1, "root", 1524, "S", "init"),
    (2, "root", 0, "SW<", "[kthreadd]"),
    (614, "root", 1520, "S", "/sbin/udhcpd /tmp/udhcpd.conf"),
    (628, "root", 1528, "S", "telnetd -l /bin/sh"),
    (
        631,
        "root",
        1532,
        "S",
        "tcpsvd -vE 0 21 ftpd -w /data/video",
    ),
    (645, "root", 1524, "S", "inetd"),
    (
        683,
        "root",
        1524,
        "S",
        "/bin/sh /bin/program.elf.respawner.sh",
    ),
    (686, "root", 32468, "S", "/bin/program.elf"),
];

/// One shell session on one drone's filesystem.
#[derive(Debug, Clone)]
pub struct Shell {
    cwd: String,
    status: i32,
    exited: bool,
    pid: u32,
}

impl Default for Shell {
    fn default() -> Self {
        Shell::new(1024)
    }
}

fn mode_string(n: &Node) -> String {
    let (t, mode) = match n {
        Node::Dir { mode } => ('d', *mode),
        Node::File { mode, .. } => ('-', *mode),
    };
    let mut s = String::from(t);
    for shift in [6u32, 3, 0] {
        let b = (mode >> shift) & 7;
        s.push(if b & 4 != 0 { 'r' } else { '-' });
        s.push(if b & 2 != 0 { 'w' } else { '-' });
        s.push(if b & 1 != 0 { 'x' } else { '-' });
    }
    s
}

/// A small regular-expression matcher: the subset of POSIX basic regular expressions that
/// `grep` and `sed` here take (`^`, `$`, `.`, `*`, `[…]`, `\` escapes; other characters are
/// literal, as BRE's parentheses and braces are without `\`).
mod re {
    #[derive(Debug, Clone)]
    enum Atom {
        Byte(u8),
        Any,
        Set(Vec<(u8, u8)>, bool),
    }
    #[derive(Debug, Clone)]
    struct Piece {
        atom: Atom,
        star: bool,
    }
    /// A compiled pattern.
    #[derive(Debug, Clone)]
    pub struct Re {
        anchored: bool,
        end: bool,
        pieces: Vec<Piece>,
        icase: bool,
    }

    /// Atoms in a pattern, at most.
    pub const MAX_ATOMS: usize = 512;

    impl Re {
        pub fn new(p: &[u8], icase: bool) -> Option<Re> {
            let mut i = 0;
            let anchored = p.first() == Some(&b'^');
            if anchored {
                i = 1;
            }
            let mut pieces: Vec<Piece> = Vec::new();
            let mut end = false;
            while let Some(&c) = p.get(i) {
                i += 1;
                let atom = match c {
                    b'$' if i == p.len() => {
                        end = true;
                        break;
                    }
                    b'.' => Atom::Any,
                    b'*' if !pieces.is_empty() => {
                        if let Some(last) = pieces.last_mut() {
                            last.star = true;
                        }
                        continue;
                    }
                    b'\\' => {
                        let e = *p.get(i)?;
                        i += 1;
                        Atom::Byte(e)
                    }
                    b'[' => {
                        let neg = p.get(i) == Some(&b'^');
                        if neg {
                            i += 1;
                        }
                        let mut ranges = Vec::new();
                        let mut first = true;
                        loop {
                            let c = *p.get(i)?;
                            i += 1;
                            if c == b']' && !first {
                                break;
                            }
                            first = false;
                            if p.get(i) == Some(&b'-') && p.get(i + 1).is_some_and(|x| *x != b']') {
                                let hi = *p.get(i + 1)?;
                                i += 2;
                                ranges.push((c, hi));
                            } else {
                                ranges.push((c, c));
                            }
                        }
                        Atom::Set(ranges, neg)
                    }
                    c => Atom::Byte(c),
                };
                pieces.push(Piece { atom, star: false });
                if pieces.len() > MAX_ATOMS {
                    return None;
                }
            }
            Some(Re {
                anchored,
                end,
                pieces,
                icase,
            })
        }

        fn one(&self, a: &Atom, c: u8) -> bool {
            let f = |x: u8| {
                if self.icase {
                    x.to_ascii_lowercase()
                } else {
                    x
                }
            };
            match a {
                Atom::Any => true,
                Atom::Byte(b) => f(*b) == f(c),
                Atom::Set(r, neg) => r.iter().any(|(lo, hi)| (*lo..=*hi).contains(&f(c))) != *neg,
            }
        }

        /// The end of the longest match of pieces `k..` at `at`, if any.
        fn here(&self, k: usize, s: &[u8], at: usize) -> Option<usize> {
            let Some(p) = self.pieces.get(k) else {
                return (!self.end || at == s.len()).then_some(at);
            };
            if p.star {
                let mut n = at;
                while s.get(n).is_some_and(|c| self.one(&p.atom, *c)) {
                    n += 1;
                }
                loop {
                    if let Some(e) = self.here(k + 1, s, n) {
                        return Some(e);
                    }
                    if n == at {
                        return None;
                    }
                    n -= 1;
                }
            }
            match s.get(at) {
                Some(c) if self.one(&p.atom, *c) => self.here(k + 1, s, at + 1),
                _ => None,
            }
        }

        /// The leftmost match at or after `from`: (start, end).
        pub fn find(&self, s: &[u8], from: usize) -> Option<(usize, usize)> {
            if self.anchored {
                return if from == 0 {
                    self.here(0, s, 0).map(|e| (0, e))
                } else {
                    None
                };
            }
            (from..=s.len()).find_map(|st| self.here(0, s, st).map(|e| (st, e)))
        }
    }
}

impl Shell {
    /// A session in `/` whose own process id (`$$`, `ps`) is `pid`.
    pub fn new(pid: u32) -> Shell {
        Shell {
            cwd: "/".into(),
            status: 0,
            exited: false,
            pid,
        }
    }

    /// The working directory.
    pub fn cwd(&self) -> &str {
        &self.cwd
    }

    /// Runs one line on `vfs`. A line that does not parse prints ash's message, status 2.
    pub fn run_line(&mut self, vfs: &mut Vfs, line: &str) -> Outcome {
        let mut sink = Sink::default();
        match parse(line) {
            Ok(list) => {
                self.exec_list(vfs, &list, b"", &mut sink);
            }
            Err(e) => {
                sink.err(&format!("sh: {e}\n"));
                self.status = 2;
            }
        }
        Outcome {
            output: sink.chunks.into_iter().flat_map(|(_, v)| v).collect(),
            status: self.status,
            exit: self.exited,
        }
    }

    fn exec_list(&mut self, vfs: &mut Vfs, list: &List, stdin: &[u8], out: &mut Sink) {
        for (first, rest) in &list.0 {
            if self.exited {
                return;
            }
            self.status = self.exec_pipeline(vfs, first, stdin, out);
            for (and, p) in rest {
                if self.exited {
                    return;
                }
                if (self.status == 0) == *and {
                    self.status = self.exec_pipeline(vfs, p, stdin, out);
                }
            }
        }
    }

    fn exec_pipeline(&mut self, vfs: &mut Vfs, p: &Pipeline, stdin: &[u8], out: &mut Sink) -> i32 {
        let mut input = stdin.to_vec();
        let mut status = 0;
        let n = p.commands.len();
        for (i, c) in p.commands.iter().enumerate() {
            if i + 1 == n {
                status = self.exec_command(vfs, c, &input, out);
            } else {
                let mut s = Sink::default();
                self.exec_command(vfs, c, &input, &mut s);
                input = s.stdout();
                for (fd, v) in s.chunks.iter().filter(|(f, _)| *f == 2) {
                    out.put(*fd, v);
                }
            }
        }
        if p.negate {
            i32::from(status == 0)
        } else {
            status
        }
    }

    fn expand(&self, w: &Word) -> String {
        w.parts
            .iter()
            .map(|p| match p {
                Part::Lit(s) => s.clone(),
                Part::Var(v) => match v.as_str() {
                    "?" => self.status.to_string(),
                    "$" => self.pid.to_string(),
                    "#" => "0".into(),
                    "0" => "sh".into(),
                    "HOME" => "/".into(),
                    "PWD" => self.cwd.clone(),
                    "PATH" => "/bin:/sbin:/usr/bin:/usr/sbin".into(),
                    "USER" | "LOGNAME" => "root".into(),
                    "SHELL" => "/bin/sh".into(),
                    _ => String::new(),
                },
            })
            .collect()
    }

    fn path(&self, p: &str) -> Result<String, VfsError> {
        Vfs::resolve(&self.cwd, p)
    }

    fn exec_command(&mut self, vfs: &mut Vfs, c: &Command, stdin: &[u8], out: &mut Sink) -> i32 {
        let (redirs, words) = match c {
            Command::Simple(w, r) => (r, Some(w)),
            Command::Group(_, r) => (r, None),
        };
        // Descriptor table: None = the parent's descriptor of the same number ... resolved
        // below as Parent(fd) or File(index).
        #[derive(Clone, Copy)]
        enum T {
            Parent(u8),
            File(usize),
            Closed,
        }
        let mut table = [T::Parent(0), T::Parent(1), T::Parent(2)];
        let mut files: Vec<(String, Vec<u8>)> = Vec::new();
        let mut input = stdin.to_vec();
        for r in redirs {
            let slot = usize::from(r.fd);
            let target = match &r.kind {
                RedirKind::Dup(m) => match table.get(usize::from(*m)) {
                    Some(t) => *t,
                    None => {
                        out.err(&format!("sh: {m}: bad file descriptor\n"));
                        return 1;
                    }
                },
                RedirKind::In(w) => {
                    let name = self.expand(w);
                    match self
                        .path(&name)
                        .and_then(|p| vfs.read(&p).map(<[u8]>::to_vec))
                    {
                        Ok(d) => {
                            if r.fd == 0 {
                                input = d;
                            }
                            T::Closed
                        }
                        Err(e) => {
                            out.err(&format!("sh: can't open {name}: {e}\n"));
                            return 1;
                        }
                    }
                }
                RedirKind::Out(w) | RedirKind::Append(w) => {
                    let name = self.expand(w);
                    let append = matches!(r.kind, RedirKind::Append(_));
                    let res = self.path(&name).and_then(|p| {
                        vfs.write(&p, b"", append)?;
                        Ok(p)
                    });
                    match res {
                        Ok(p) => {
                            files.push((p, Vec::new()));
                            T::File(files.len() - 1)
                        }
                        Err(e) => {
                            out.err(&format!("sh: can't create {name}: {e}\n"));
                            return 1;
                        }
                    }
                }
            };
            if r.fd == 0 && matches!(r.kind, RedirKind::In(_)) {
                continue;
            }
            if let Some(s) = table.get_mut(slot) {
                *s = target;
            }
        }
        let mut inner = Sink::default();
        let status = match (c, words) {
            (Command::Group(list, _), _) => {
                self.exec_list(vfs, list, &input, &mut inner);
                self.status
            }
            (_, Some(words)) => {
                let argv: Vec<String> = words.iter().map(|w| self.expand(w)).collect();
                if argv.is_empty() {
                    0
                } else {
                    self.applet(vfs, &argv, &input, &mut inner)
                }
            }
            _ => 0,
        };
        for (fd, bytes) in inner.chunks {
            match table.get(usize::from(fd)) {
                Some(T::Parent(p)) => out.put(*p, &bytes),
                Some(T::File(i)) => {
                    if let Some((_, v)) = files.get_mut(*i) {
                        v.extend_from_slice(&bytes);
                    }
                }
                _ => {}
            }
        }
        for (p, data) in files {
            if let Err(e) = vfs.write(&p, &data, true) {
                out.err(&format!("sh: write error: {e}\n"));
                return 1;
            }
        }
        status
    }

    fn applet(&mut self, vfs: &mut Vfs, argv: &[String], stdin: &[u8], out: &mut Sink) -> i32 {
        let name = argv
            .first()
            .map(|s| s.strip_prefix("/bin/").unwrap_or(s))
            .unwrap_or("");
        let args: Vec<&str> = argv.iter().skip(1).map(String::as_str).collect();
        // Options: leading "-xyz" words (until "--" or a non-option).
        let split = |args: &[&str]| -> (String, Vec<String>) {
            let mut flags = String::new();
            let mut rest = Vec::new();
            let mut done = false;
            for a in args {
                if !done && *a == "--" {
                    done = true;
                } else if !done && a.len() > 1 && a.starts_with('-') {
                    flags.push_str(a.get(1..).unwrap_or(""));
                } else {
                    done = true;
                    rest.push((*a).to_string());
                }
            }
            (flags, rest)
        };
        let fail = |out: &mut Sink, what: &str, e: VfsError| {
            out.err(&format!("{name}: {what}: {e}\n"));
            1
        };
        match name {
            "true" | ":" => 0,
            "false" => 1,
            "exit" => {
                self.exited = true;
                args.first()
                    .and_then(|s| s.parse::<i32>().ok())
                    .unwrap_or(self.status)
            }
            "echo" => {
                let (nl, words) = match args.first() {
                    Some(&"-n") => (false, args.get(1..).unwrap_or(&[])),
                    _ => (true, &args[..]),
                };
                out.out(&words.join(" "));
                if nl {
                    out.out("\n");
                }
                0
            }
            "pwd" => {
                out.out(&format!("{}\n", self.cwd));
                0
            }
            "cd" => {
                let to = args.first().copied().unwrap_or("/");
                // ash: a failed cd is an error of the shell, status 2.
                match self.path(to) {
                    Ok(p) if vfs.is_dir(&p) => {
                        self.cwd = p;
                        0
                    }
                    Ok(p) => {
                        let why = if vfs.get(&p).is_some() {
                            VfsError::NotADirectory
                        } else {
                            VfsError::NotFound
                        };
                        out.err(&format!("sh: cd: can't cd to {to}: {why}\n"));
                        2
                    }
                    Err(e) => {
                        out.err(&format!("sh: cd: can't cd to {to}: {e}\n"));
                        2
                    }
                }
            }
            "test" | "[" => {
                let mut a: Vec<&str> = args.clone();
                if name == "[" {
                    if a.last() != Some(&"]") {
                        out.err("[: missing ]\n");
                        return 2;
                    }
                    a.pop();
                }
                self.test(vfs, &a, out)
            }
            "cat" => {
                let files = if args.is_empty() { vec!["-"] } else { args };
                let mut st = 0;
                for f in files {
                    if f == "-" {
                        out.put(1, stdin);
                        continue;
                    }
                    match self.path(f).and_then(|p| vfs.read(&p).map(<[u8]>::to_vec)) {
                        Ok(d) => out.put(1, &d),
                        Err(e) => st = fail(out, f, e),
                    }
                }
                st
            }
            "ls" => {
                let (flags, paths) = split(&args);
                let long = flags.contains('l');
                let all = flags.contains('a');
                let paths = if paths.is_empty() {
                    vec![".".to_string()]
                } else {
                    paths
                };
                let many = paths.len() > 1;
                // As ls does: the missing ones (errors), then files, then directories, each
                // sorted.
                let mut paths = paths;
                paths.sort_by_key(|p| {
                    let kind = match self.path(p).ok().and_then(|a| vfs.get(&a)) {
                        None => 0,
                        Some(Node::File { .. }) => 1,
                        Some(Node::Dir { .. }) => 2,
                    };
                    (kind, p.clone())
                });
                let mut st = 0;
                let line = |n: &Node, name: &str| -> String {
                    if long {
                        let size = match n {
                            Node::File { data, .. } => data.len(),
                            Node::Dir { .. } => 0,
                        };
                        format!(
                            "{}    1 root     root     {size:>9} Jan  1 00:00 {name}\n",
                            mode_string(n)
                        )
                    } else {
                        format!("{name}\n")
                    }
                };
                for p in &paths {
                    let abs = match self.path(p) {
                        Ok(a) => a,
                        Err(e) => {
                            st = fail(out, p, e);
                            continue;
                        }
                    };
                    match vfs.get(&abs) {
                        None => {
                            out.err(&format!("ls: {p}: No such file or directory\n"));
                            st = 1;
                        }
                        Some(n @ Node::File { .. }) => out.out(&line(n, p)),
                        Some(Node::Dir { .. }) => {
                            if many {
                                out.out(&format!("{p}:\n"));
                            }
                            if let Ok(entries) = vfs.list(&abs) {
                                for (name, n) in entries {
                                    if all || !name.starts_with('.') {
                                        out.out(&line(n, &name));
                                    }
                                }
                            }
                        }
                    }
                }
                st
            }
            "ps" => {
                out.out("  PID USER       VSZ STAT COMMAND\n");
                for (pid, user, vsz, stat, cmd) in PROCESSES {
                    out.out(&format!("{pid:>5} {user:<8} {vsz:>5} {stat:<4} {cmd}\n"));
                }
                out.out(&format!("{:>5} root      1528 S    -sh\n", self.pid));
                out.out(&format!("{:>5} root      1524 R    ps\n", self.pid + 1));
                0
            }
            "pidof" => {
                let mut found = Vec::new();
                for want in &args {
                    for (pid, _, _, _, cmd) in PROCESSES {
                        let prog = cmd.split_whitespace().next().unwrap_or("");
                        if Vfs::base_name(prog) == *want {
                            found.push(pid.to_string());
                        }
                    }
                }
                if found.is_empty() {
                    1
                } else {
                    out.out(&format!("{}\n", found.join(" ")));
                    0
                }
            }
            "mkdir" => {
                let (flags, dirs) = split(&args);
                let parents = flags.contains('p');
                let mut st = 0;
                for d in dirs {
                    let Ok(abs) = self.path(&d) else {
                        st = fail(out, &d, VfsError::Invalid);
                        continue;
                    };
                    if parents {
                        let mut at = String::new();
                        for c in abs.split('/').filter(|c| !c.is_empty()) {
                            at = format!("{at}/{c}");
                            if vfs.is_dir(&at) {
                                continue;
                            }
                            if let Err(e) = vfs.mkdir(&at) {
                                st = fail(out, &format!("can't create directory '{d}'"), e);
                                break;
                            }
                        }
                    } else if let Err(e) = vfs.mkdir(&abs) {
                        st = fail(out, &format!("can't create directory '{d}'"), e);
                    }
                }
                st
            }
            "mv" | "cp" => {
                let (_, files) = split(&args);
                let [from, to] = files.as_slice() else {
                    out.err(&format!(
                        "BusyBox v1.14.0 multi-call binary\n\nUsage: {name} SOURCE DEST\n"
                    ));
                    return 1;
                };
                let (Ok(f), Ok(t)) = (self.path(from), self.path(to)) else {
                    return fail(out, from, VfsError::Invalid);
                };
                let r = if name == "mv" {
                    vfs.rename(&f, &t)
                } else {
                    match vfs.get(&f).cloned() {
                        Some(Node::File { data, mode }) => {
                            let t = if vfs.is_dir(&t) {
                                format!("{}/{}", t.trim_end_matches('/'), Vfs::base_name(&f))
                            } else {
                                t
                            };
                            vfs.write(&t, &data, false)
                                .and_then(|()| vfs.chmod(&t, mode))
                        }
                        Some(Node::Dir { .. }) => Err(VfsError::IsADirectory),
                        None => Err(VfsError::NotFound),
                    }
                };
                match r {
                    Ok(()) => 0,
                    Err(e) => fail(out, &format!("can't {name} '{from}'"), e),
                }
            }
            "rm" => {
                let (flags, paths) = split(&args);
                let force = flags.contains('f');
                let rec = flags.contains('r') || flags.contains('R');
                let mut st = 0;
                for p in paths {
                    let r = self.path(&p).and_then(|a| {
                        if vfs.is_dir(&a) && !rec {
                            Err(VfsError::IsADirectory)
                        } else {
                            vfs.remove(&a, rec)
                        }
                    });
                    match r {
                        Ok(()) => {}
                        Err(VfsError::NotFound) if force => {}
                        Err(e) => st = fail(out, &format!("can't remove '{p}'"), e),
                    }
                }
                st
            }
            "chmod" => {
                let (Some(mode), files) = (args.first(), args.get(1..).unwrap_or(&[])) else {
                    out.err("chmod: missing operand\n");
                    return 1;
                };
                let mut st = 0;
                for f in files {
                    let r = self.path(f).and_then(|p| {
                        let cur = match vfs.get(&p) {
                            Some(Node::File { mode, .. } | Node::Dir { mode }) => *mode,
                            None => return Err(VfsError::NotFound),
                        };
                        let new = if let Ok(m) = u32::from_str_radix(mode, 8) {
                            m
                        } else {
                            let (who, rest) =
                                mode.split_at(mode.find(['+', '-', '=']).ok_or(VfsError::Invalid)?);
                            let mut bits = 0;
                            for c in rest.chars().skip(1) {
                                bits |= match c {
                                    'r' => 0o444,
                                    'w' => 0o222,
                                    'x' => 0o111,
                                    _ => return Err(VfsError::Invalid),
                                };
                            }
                            if !who.is_empty() && !who.contains('a') {
                                let mut mask = 0;
                                for c in who.chars() {
                                    mask |= match c {
                                        'u' => 0o700,
                                        'g' => 0o070,
                                        'o' => 0o007,
                                        _ => return Err(VfsError::Invalid),
                                    };
                                }
                                bits &= mask;
                            }
                            match rest.chars().next() {
                                Some('+') => cur | bits,
                                Some('-') => cur & !bits,
                                _ => bits,
                            }
                        };
                        vfs.chmod(&p, new)
                    });
                    if let Err(e) = r {
                        st = fail(out, f, e);
                    }
                }
                st
            }
            "touch" => {
                let (_, files) = split(&args);
                let mut st = 0;
                for f in files {
                    let r = self.path(&f).and_then(|p| {
                        if vfs.get(&p).is_some() {
                            if p.starts_with("/proc") || p == "/" {
                                Err(VfsError::ReadOnly)
                            } else {
                                Ok(())
                            }
                        } else {
                            vfs.write(&p, b"", true)
                        }
                    });
                    if let Err(e) = r {
                        st = fail(out, &f, e);
                    }
                }
                st
            }
            "grep" => {
                let mut flags = String::new();
                let mut rest: Vec<&str> = Vec::new();
                let mut pattern: Option<&str> = None;
                let mut it = args.iter();
                while let Some(a) = it.next() {
                    if *a == "-e" {
                        pattern = it.next().copied();
                    } else if a.len() > 1 && a.starts_with('-') && rest.is_empty() {
                        flags.push_str(a.get(1..).unwrap_or(""));
                    } else {
                        rest.push(a);
                    }
                }
                let pattern = match pattern {
                    Some(p) => p,
                    None if !rest.is_empty() => rest.remove(0),
                    None => {
                        out.err("BusyBox v1.14.0 multi-call binary\n\nUsage: grep [-HhrilLnqvsoeFEABC] PATTERN [FILEs...]\n");
                        return 2;
                    }
                };
                let fixed = flags.contains('F');
                let Some(re) = (if fixed {
                    let mut esc = Vec::new();
                    for b in pattern.bytes() {
                        esc.extend_from_slice(&[b'\\', b]);
                    }
                    re::Re::new(&esc, flags.contains('i'))
                } else {
                    re::Re::new(pattern.as_bytes(), flags.contains('i'))
                }) else {
                    out.err("grep: bad regex\n");
                    return 2;
                };
                let invert = flags.contains('v');
                let count = flags.contains('c');
                let quiet = flags.contains('q');
                let files: Vec<&str> = if rest.is_empty() { vec!["-"] } else { rest };
                let named = files.len() > 1;
                let mut total = 0usize;
                let mut st = 0;
                for f in files {
                    let data = if f == "-" {
                        stdin.to_vec()
                    } else {
                        match self.path(f).and_then(|p| vfs.read(&p).map(<[u8]>::to_vec)) {
                            Ok(d) => d,
                            Err(e) => {
                                if !flags.contains('s') {
                                    out.err(&format!("grep: {f}: {e}\n"));
                                }
                                st = 2;
                                continue;
                            }
                        }
                    };
                    let mut n = 0usize;
                    for line in lines(&data) {
                        if re.find(line, 0).is_some() != invert {
                            n += 1;
                            if !count && !quiet {
                                if named {
                                    out.out(&format!("{f}:"));
                                }
                                out.put(1, line);
                                out.out("\n");
                            }
                        }
                    }
                    if count && !quiet {
                        if named {
                            out.out(&format!("{f}:"));
                        }
                        out.out(&format!("{n}\n"));
                    }
                    total += n;
                }
                if total > 0 {
                    0
                } else if st != 0 {
                    st
                } else {
                    1
                }
            }
            "wc" => {
                // BusyBox 1.35's layout (the one the tests compare with): counts separated by
                // one space, a leading space and a total line for several files.
                let (flags, files) = split(&args);
                let all = flags.is_empty();
                let (l, w, c) = (
                    all || flags.contains('l'),
                    all || flags.contains('w'),
                    all || flags.contains('c'),
                );
                let count = |data: &[u8]| -> [usize; 3] {
                    [
                        data.iter().filter(|b| **b == b'\n').count(),
                        data.split(|b| b.is_ascii_whitespace())
                            .filter(|s| !s.is_empty())
                            .count(),
                        data.len(),
                    ]
                };
                let several = files.len() > 1;
                let report = |n: [usize; 3], name: Option<&str>, out: &mut Sink| {
                    let cols: Vec<String> = [l, w, c]
                        .iter()
                        .zip(n)
                        .filter(|(on, _)| **on)
                        .map(|(_, n)| n.to_string())
                        .collect();
                    let lead = if several { " " } else { "" };
                    let name = name.map(|n| format!(" {n}")).unwrap_or_default();
                    out.out(&format!("{lead}{}{name}\n", cols.join(" ")));
                };
                let mut st = 0;
                if files.is_empty() {
                    report(count(stdin), None, out);
                }
                let mut total = [0usize; 3];
                for f in &files {
                    match self.path(f).and_then(|p| vfs.read(&p).map(<[u8]>::to_vec)) {
                        Ok(d) => {
                            let n = count(&d);
                            for (t, x) in total.iter_mut().zip(n) {
                                *t += x;
                            }
                            report(n, Some(f), out);
                        }
                        Err(e) => st = fail(out, f, e),
                    }
                }
                if several {
                    report(total, Some("total"), out);
                }
                st
            }
            "sed" => self.sed(vfs, &args, stdin, out),
            "sync" | "sleep" | "usleep" => 0,
            "mount" => {
                if args.is_empty() {
                    out.out(crate::vfs::PROC_MOUNTS);
                    return 0;
                }
                if args.first() == Some(&"-o")
                    && args.get(1).is_some_and(|o| o.starts_with("remount"))
                {
                    return 0;
                }
                let dev = args
                    .iter()
                    .rfind(|a| !a.starts_with('-'))
                    .copied()
                    .unwrap_or("");
                out.err(&format!(
                    "mount: mounting {} failed: No such device\n",
                    args.get(args.len().saturating_sub(2))
                        .copied()
                        .unwrap_or(dev)
                ));
                1
            }
            "umount" => {
                out.err(&format!(
                    "umount: can't umount {}: Invalid argument\n",
                    args.first().copied().unwrap_or("")
                ));
                1
            }
            "kill" | "killall" | "reboot" | "halt" | "poweroff" => {
                out.err(&format!(
                    "{name}: not simulated: the simulated drone's processes keep running\n"
                ));
                1
            }
            "uname" => {
                if args.contains(&"-a") {
                    out.out("Linux uclibc 2.6.32.9-g0d605ac #1 PREEMPT Mon Feb 25 16:42:53 CET 2013 armv7l GNU/Linux\n");
                } else if args.contains(&"-r") {
                    out.out("2.6.32.9-g0d605ac\n");
                } else {
                    out.out("Linux\n");
                }
                0
            }
            "help" => {
                out.out("\nBuilt-in commands:\n-------------------\n\t. : [ [[ bg break cd chdir continue echo eval exec exit export false fg hash help jobs kill let local pwd read readonly return set shift source test times trap true type ulimit umask unset wait\n\n");
                0
            }
            "" => 0,
            other => {
                out.err(&format!("sh: {other}: not found\n"));
                127
            }
        }
    }

    fn test(&self, vfs: &Vfs, a: &[&str], out: &mut Sink) -> i32 {
        let node = |p: &str| self.path(p).ok().and_then(|p| vfs.get(&p).cloned());
        let r = match a {
            [] => false,
            ["!", rest @ ..] => return 1 - self.test(vfs, rest, out).min(1),
            [s] => !s.is_empty(),
            [op, p] => match *op {
                "-e" => node(p).is_some(),
                "-f" => matches!(node(p), Some(Node::File { .. })),
                "-d" => matches!(node(p), Some(Node::Dir { .. })),
                "-s" => matches!(node(p), Some(Node::File { data, .. }) if !data.is_empty()),
                "-r" | "-w" => node(p).is_some(),
                "-x" => matches!(
                    node(p),
                    Some(Node::File { mode, .. } | Node::Dir { mode }) if mode & 0o111 != 0
                ),
                "-z" => p.is_empty(),
                "-n" => !p.is_empty(),
                _ => {
                    out.err(&format!("test: {op}: unknown operand\n"));
                    return 2;
                }
            },
            [x, op, y] => {
                let num = |s: &str| s.trim().parse::<i64>().ok();
                match *op {
                    "=" | "==" => x == y,
                    "!=" => x != y,
                    "-eq" | "-ne" | "-lt" | "-gt" | "-le" | "-ge" => {
                        let (Some(a), Some(b)) = (num(x), num(y)) else {
                            out.err("test: bad number\n");
                            return 2;
                        };
                        match *op {
                            "-eq" => a == b,
                            "-ne" => a != b,
                            "-lt" => a < b,
                            "-gt" => a > b,
                            "-le" => a <= b,
                            _ => a >= b,
                        }
                    }
                    _ => {
                        out.err(&format!("test: {op}: unknown operand\n"));
                        return 2;
                    }
                }
            }
            _ => {
                out.err("test: too many arguments\n");
                return 2;
            }
        };
        i32::from(!r)
    }

    fn sed(&self, vfs: &Vfs, args: &[&str], stdin: &[u8], out: &mut Sink) -> i32 {
        let mut script = None;
        let mut files = Vec::new();
        let mut it = args.iter();
        while let Some(a) = it.next() {
            match *a {
                "-e" => script = it.next().copied(),
                _ if script.is_none() => script = Some(a),
                _ => files.push(*a),
            }
        }
        let Some(script) = script else {
            out.err("Usage: sed [-e SCRIPT] SCRIPT [FILE]...\n");
            return 1;
        };
        // s<d>RE<d>REPL<d>FLAGS
        let b = script.as_bytes();
        let bad = |out: &mut Sink| {
            out.err(&format!(
                "sed: unsupported command {script} (only s/RE/REPL/[g] is simulated)\n"
            ));
            1
        };
        if b.first() != Some(&b's') || b.len() < 4 {
            return bad(out);
        }
        let d = b.get(1).copied().unwrap_or(b'/');
        let mut fields: Vec<Vec<u8>> = vec![Vec::new()];
        let mut i = 2;
        while let Some(&c) = b.get(i) {
            i += 1;
            if c == b'\\' && b.get(i) == Some(&d) {
                if let Some(f) = fields.last_mut() {
                    f.push(d);
                }
                i += 1;
            } else if c == d && fields.len() < 3 {
                fields.push(Vec::new());
            } else {
                if let Some(f) = fields.last_mut() {
                    f.push(c);
                }
            }
        }
        let [pat, repl, fl] = fields.as_slice() else {
            return bad(out);
        };
        let global = fl.contains(&b'g');
        let Some(re) = re::Re::new(pat, fl.contains(&b'I')) else {
            return bad(out);
        };
        let mut st = 0;
        let mut inputs: Vec<Vec<u8>> = Vec::new();
        if files.is_empty() {
            inputs.push(stdin.to_vec());
        }
        for f in files {
            match self.path(f).and_then(|p| vfs.read(&p).map(<[u8]>::to_vec)) {
                Ok(d) => inputs.push(d),
                Err(e) => {
                    out.err(&format!("sed: {f}: {e}\n"));
                    st = 1;
                }
            }
        }
        for data in inputs {
            for line in lines(&data) {
                let mut res = Vec::new();
                let mut at = 0;
                while at <= line.len() {
                    let Some((s, e)) = re.find(line, at) else {
                        break;
                    };
                    res.extend_from_slice(line.get(at..s).unwrap_or(&[]));
                    let m = line.get(s..e).unwrap_or(&[]);
                    let mut k = 0;
                    while let Some(&c) = repl.get(k) {
                        k += 1;
                        match c {
                            b'&' => res.extend_from_slice(m),
                            b'\\' => {
                                if let Some(&n) = repl.get(k) {
                                    k += 1;
                                    res.push(if n == b'n' { b'\n' } else { n });
                                }
                            }
                            c => res.push(c),
                        }
                    }
                    if e == s {
                        if let Some(&c) = line.get(e) {
                            res.push(c);
                        }
                        at = e + 1;
                    } else {
                        at = e;
                    }
                    if !global {
                        break;
                    }
                }
                res.extend_from_slice(line.get(at.min(line.len())..).unwrap_or(&[]));
                out.put(1, &res);
                out.out("\n");
            }
        }
        st
    }
}

/// The lines of a text (without their `\n`; a last line without one counts).
fn lines(data: &[u8]) -> impl Iterator<Item = &[u8]> {
    let body = data.strip_suffix(b"\n").unwrap_or(data);
    let empty = data.is_empty();
    body.split(|b| *b == b'\n').filter(move |_| !empty)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(sh: &mut Shell, v: &mut Vfs, l: &str) -> (String, i32) {
        let o = sh.run_line(v, l);
        (String::from_utf8_lossy(&o.output).into_owned(), o.status)
    }

    #[test]
    fn install_sh_s_wrapper_runs() {
        let mut v = Vfs::drone();
        let mut sh = Shell::new(900);
        let (o, _) = run(
            &mut sh,
            &mut v,
            "{ echo ready ; } >/tmp/adis-install.ab 2>&1; echo ADISab''R$?; sed 's/^/ADISab'O'/' /tmp/adis-install.ab; rm -f /tmp/adis-install.ab; echo ADISab''E",
        );
        assert_eq!(o, "ADISabR0\nADISabOready\nADISabE\n");
        assert!(v.get("/tmp/adis-install.ab").is_none());
        let (o, s) = run(
            &mut sh,
            &mut v,
            "grep -c 'ADIS hook' /etc/init.d/rcS || true",
        );
        assert_eq!((o.as_str(), s), ("0\n", 0));
        let (o, s) = run(&mut sh, &mut v, "test -f /nope || echo no; false && echo x");
        assert_eq!((o.as_str(), s), ("no\n", 1));
        let (o, _) = run(
            &mut sh,
            &mut v,
            "echo a b > /tmp/x; echo c >> /tmp/x; wc -c < /tmp/x; cat /tmp/x | grep -v a",
        );
        assert_eq!(o, "6\nc\n");
        let (o, s) = run(
            &mut sh,
            &mut v,
            "cd /tmp/../../..; pwd; cat /etc/shadow; ls /nope 2>/dev/null",
        );
        assert_eq!(
            (o.as_str(), s),
            ("/\ncat: /etc/shadow: No such file or directory\n", 1)
        );
    }
}
