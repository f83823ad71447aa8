//! The simulated drone's filesystem: in memory, bounded, one per drone, shared by its telnet
//! shell ([`crate::shell`]) and its FTP server ([`crate::ftp`]).
//!
//! Paths are resolved lexically (`.` and `..` inside the tree, never above `/`), so nothing
//! reaches the host's filesystem: there is none behind it. The total size of the files and the
//! number of entries are bounded ([`Vfs::MAX_BYTES`], [`Vfs::MAX_ENTRIES`]); a write past
//! them fails with [`VfsError::NoSpace`], as on a full flash.

use std::collections::BTreeMap;

/// One entry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Node {
    /// A directory, with its permission bits.
    Dir {
        /// Permission bits (0o755).
        mode: u32,
    },
    /// A regular file.
    File {
        /// Its bytes.
        data: Vec<u8>,
        /// Permission bits (0o644, 0o755...).
        mode: u32,
    },
}

/// Why a filesystem operation failed (the messages are BusyBox's `strerror` texts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum VfsError {
    /// No such entry (or a parent is missing).
    #[error("No such file or directory")]
    NotFound,
    /// A file where a directory was needed.
    #[error("Not a directory")]
    NotADirectory,
    /// A directory where a file was needed.
    #[error("Is a directory")]
    IsADirectory,
    /// The entry exists.
    #[error("File exists")]
    Exists,
    /// The directory is not empty.
    #[error("Directory not empty")]
    NotEmpty,
    /// Read-only part of the tree (/proc, /dev, /).
    #[error("Permission denied")]
    ReadOnly,
    /// Past [`Vfs::MAX_BYTES`] or [`Vfs::MAX_ENTRIES`].
    #[error("No space left on device")]
    NoSpace,
    /// A path too long or with a NUL byte.
    #[error("Invalid argument")]
    Invalid,
}

/// The stock `/etc/init.d/rcS` of the simulated drone (the start of the real fw 2.4 one:
/// unaligned accesses trap, overcommit off, Wi-Fi set-up, then the update check that starts
/// program.elf; ../shared/reference/ardrone-protocol.md, "Platform").
pub const STOCK_RCS: &str = "#!/bin/sh\n\
# /etc/init.d/rcS of the simulated AR.Drone 2.0 (shortened from fw 2.4)\n\
echo 5 > /proc/cpu/alignment\n\
echo 2 > /proc/sys/vm/overcommit_memory\n\
/bin/wifi_setup.sh &\n\
/bin/check_update.sh\n";

/// What `/proc/mounts` of the simulated drone says.
pub const PROC_MOUNTS: &str = "rootfs / rootfs rw 0 0\n\
ubi0:ubifs / ubifs rw,relatime 0 0\n\
proc /proc proc rw,relatime 0 0\n\
tmpfs /tmp tmpfs rw,relatime 0 0\n\
ubi1:data /data ubifs rw,relatime 0 0\n";

/// The filesystem of one simulated drone.
#[derive(Debug, Clone)]
pub struct Vfs {
    nodes: BTreeMap<String, Node>,
    bytes: usize,
}

impl Default for Vfs {
    fn default() -> Self {
        Vfs::drone()
    }
}

/// The applets of the simulated BusyBox (what `ls /bin` shows, besides the firmware's files).
pub const BIN_FILES: &[&str] = &[
    "busybox",
    "sh",
    "ash",
    "cat",
    "chmod",
    "cp",
    "echo",
    "grep",
    "ls",
    "mkdir",
    "mount",
    "mv",
    "pidof",
    "ps",
    "rm",
    "sed",
    "sync",
    "test",
    "touch",
    "wc",
    "program.elf",
    "wifi_setup.sh",
    "check_update.sh",
];

impl Vfs {
    /// Bytes of all files together, at most (16 MiB: the drone's /data partition is larger,
    /// but a simulation needs no more).
    pub const MAX_BYTES: usize = 16 << 20;
    /// Files and directories, at most.
    pub const MAX_ENTRIES: usize = 4096;
    /// Length of a path, at most (Linux's PATH_MAX).
    pub const MAX_PATH: usize = 4096;

    /// An empty tree (only `/`).
    pub fn empty() -> Vfs {
        let mut nodes = BTreeMap::new();
        nodes.insert("/".to_string(), Node::Dir { mode: 0o755 });
        Vfs { nodes, bytes: 0 }
    }

    /// The stock drone's tree: /bin (BusyBox and the firmware), /etc/init.d/rcS, /data/video
    /// (what FTP serves), /tmp, /dev/null, /proc/mounts.
    pub fn drone() -> Vfs {
        let mut v = Vfs::empty();
        for d in [
            "/bin",
            "/dev",
            "/etc",
            "/etc/init.d",
            "/data",
            "/data/video",
            "/proc",
            "/tmp",
            "/lib",
            "/sbin",
            "/usr",
            "/var",
        ] {
            v.nodes.insert(d.to_string(), Node::Dir { mode: 0o755 });
        }
        let mut put = |p: &str, data: &[u8], mode: u32| {
            v.bytes += data.len();
            v.nodes.insert(
                p.to_string(),
                Node::File {
                    data: data.to_vec(),
                    mode,
                },
            );
        };
        for b in BIN_FILES {
            put(&format!("/bin/{b}"), b"", 0o755);
        }
        put("/etc/init.d/rcS", STOCK_RCS.as_bytes(), 0o755);
        put("/dev/null", b"", 0o666);
        put("/proc/mounts", PROC_MOUNTS.as_bytes(), 0o444);
        put(
            "/data/config.ini",
            include_bytes!("default-config.ini"),
            0o644,
        );
        v
    }

    /// `path` made absolute against `cwd` and normalized (`.`, `..`, repeated slashes), never
    /// above `/`.
    pub fn resolve(cwd: &str, path: &str) -> Result<String, VfsError> {
        if path.len() > Self::MAX_PATH || path.contains('\0') {
            return Err(VfsError::Invalid);
        }
        let mut parts: Vec<&str> = Vec::new();
        let joined;
        let full = if path.starts_with('/') {
            path
        } else {
            joined = format!("{cwd}/{path}");
            &joined
        };
        for c in full.split('/') {
            match c {
                "" | "." => {}
                ".." => {
                    parts.pop();
                }
                c => parts.push(c),
            }
        }
        Ok(format!("/{}", parts.join("/")))
    }

    fn parent(path: &str) -> &str {
        match path.rfind('/') {
            Some(0) | None => "/",
            Some(i) => path.get(..i).unwrap_or("/"),
        }
    }

    /// The last component of an absolute path.
    pub fn base_name(path: &str) -> &str {
        path.rsplit('/').next().unwrap_or(path)
    }

    fn read_only(path: &str) -> bool {
        path == "/" || path.starts_with("/proc") || path == "/dev" || path.starts_with("/dev/")
    }

    /// The entry at an absolute, normalized path.
    pub fn get(&self, path: &str) -> Option<&Node> {
        self.nodes.get(path)
    }

    /// Whether `path` is a directory.
    pub fn is_dir(&self, path: &str) -> bool {
        matches!(self.nodes.get(path), Some(Node::Dir { .. }))
    }

    /// The bytes of a file.
    pub fn read(&self, path: &str) -> Result<&[u8], VfsError> {
        match self.nodes.get(path) {
            Some(Node::File { data, .. }) => Ok(data),
            Some(Node::Dir { .. }) => Err(VfsError::IsADirectory),
            None => Err(VfsError::NotFound),
        }
    }

    fn check_parent(&self, path: &str) -> Result<(), VfsError> {
        match self.nodes.get(Self::parent(path)) {
            Some(Node::Dir { .. }) => Ok(()),
            Some(Node::File { .. }) => Err(VfsError::NotADirectory),
            None => Err(VfsError::NotFound),
        }
    }

    /// Writes (or, with `append`, extends) a file, creating it (mode 0o644) if missing.
    /// Writes to /dev/null vanish.
    pub fn write(&mut self, path: &str, bytes: &[u8], append: bool) -> Result<(), VfsError> {
        if path == "/dev/null" {
            return Ok(());
        }
        if Self::read_only(path) {
            return Err(VfsError::ReadOnly);
        }
        self.check_parent(path)?;
        let old = match self.nodes.get(path) {
            Some(Node::Dir { .. }) => return Err(VfsError::IsADirectory),
            Some(Node::File { data, .. }) => data.len(),
            None => {
                if self.nodes.len() >= Self::MAX_ENTRIES {
                    return Err(VfsError::NoSpace);
                }
                0
            }
        };
        let new_len = if append {
            old.saturating_add(bytes.len())
        } else {
            bytes.len()
        };
        if self.bytes - old + new_len > Self::MAX_BYTES {
            return Err(VfsError::NoSpace);
        }
        self.bytes = self.bytes - old + new_len;
        match self.nodes.entry(path.to_string()).or_insert(Node::File {
            data: Vec::new(),
            mode: 0o644,
        }) {
            Node::File { data, .. } => {
                if !append {
                    data.clear();
                }
                data.extend_from_slice(bytes);
            }
            Node::Dir { .. } => return Err(VfsError::IsADirectory),
        }
        Ok(())
    }

    /// Room left for file bytes.
    pub fn free_bytes(&self) -> usize {
        Self::MAX_BYTES.saturating_sub(self.bytes)
    }

    /// Creates a directory (its parent must exist).
    pub fn mkdir(&mut self, path: &str) -> Result<(), VfsError> {
        if self.nodes.contains_key(path) {
            return Err(VfsError::Exists);
        }
        if Self::read_only(path) {
            return Err(VfsError::ReadOnly);
        }
        self.check_parent(path)?;
        if self.nodes.len() >= Self::MAX_ENTRIES {
            return Err(VfsError::NoSpace);
        }
        self.nodes
            .insert(path.to_string(), Node::Dir { mode: 0o755 });
        Ok(())
    }

    /// The names in a directory, sorted.
    pub fn list(&self, dir: &str) -> Result<Vec<(String, &Node)>, VfsError> {
        match self.nodes.get(dir) {
            Some(Node::Dir { .. }) => {}
            Some(Node::File { .. }) => return Err(VfsError::NotADirectory),
            None => return Err(VfsError::NotFound),
        }
        let prefix = if dir == "/" {
            "/".to_string()
        } else {
            format!("{dir}/")
        };
        Ok(self
            .nodes
            .range(prefix.clone()..)
            .take_while(|(k, _)| k.starts_with(&prefix))
            .filter(|(k, _)| {
                k.len() > prefix.len() && !k.get(prefix.len()..).unwrap_or("").contains('/')
            })
            .map(|(k, n)| (k.get(prefix.len()..).unwrap_or("").to_string(), n))
            .collect())
    }

    /// Removes a file, or a directory (`recursive`, or empty).
    pub fn remove(&mut self, path: &str, recursive: bool) -> Result<(), VfsError> {
        if Self::read_only(path) {
            return Err(VfsError::ReadOnly);
        }
        match self.nodes.get(path) {
            None => Err(VfsError::NotFound),
            Some(Node::File { data, .. }) => {
                self.bytes -= data.len();
                self.nodes.remove(path);
                Ok(())
            }
            Some(Node::Dir { .. }) => {
                let prefix = format!("{path}/");
                let below: Vec<String> = self
                    .nodes
                    .range(prefix.clone()..)
                    .take_while(|(k, _)| k.starts_with(&prefix))
                    .map(|(k, _)| k.clone())
                    .collect();
                if !below.is_empty() && !recursive {
                    return Err(VfsError::NotEmpty);
                }
                for k in below.iter().chain(std::iter::once(&path.to_string())) {
                    if let Some(Node::File { data, .. }) = self.nodes.remove(k) {
                        self.bytes -= data.len();
                    }
                }
                Ok(())
            }
        }
    }

    /// Renames a file or directory (into `to`, or into the directory `to`).
    pub fn rename(&mut self, from: &str, to: &str) -> Result<(), VfsError> {
        if Self::read_only(from) || Self::read_only(to) {
            return Err(VfsError::ReadOnly);
        }
        if !self.nodes.contains_key(from) {
            return Err(VfsError::NotFound);
        }
        let to = if self.is_dir(to) {
            format!("{}/{}", to.trim_end_matches('/'), Self::base_name(from))
        } else {
            to.to_string()
        };
        if to == from {
            return Ok(());
        }
        if to.starts_with(&format!("{from}/")) {
            return Err(VfsError::Invalid);
        }
        self.check_parent(&to)?;
        if self.is_dir(&to) {
            return Err(VfsError::Exists);
        }
        if let Some(Node::File { data, .. }) = self.nodes.remove(&to) {
            self.bytes -= data.len();
        }
        let prefix = format!("{from}/");
        let moved: Vec<String> = std::iter::once(from.to_string())
            .chain(
                self.nodes
                    .range(prefix.clone()..)
                    .take_while(|(k, _)| k.starts_with(&prefix))
                    .map(|(k, _)| k.clone()),
            )
            .collect();
        for k in moved {
            if let Some(n) = self.nodes.remove(&k) {
                let rest = k.get(from.len()..).unwrap_or("");
                self.nodes.insert(format!("{to}{rest}"), n);
            }
        }
        Ok(())
    }

    /// Sets the permission bits.
    pub fn chmod(&mut self, path: &str, new: u32) -> Result<(), VfsError> {
        if Self::read_only(path) {
            return Err(VfsError::ReadOnly);
        }
        match self.nodes.get_mut(path) {
            Some(Node::File { mode, .. } | Node::Dir { mode }) => {
                *mode = new & 0o7777;
                Ok(())
            }
            None => Err(VfsError::NotFound),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_stay_inside_and_quota_holds() {
        assert_eq!(Vfs::resolve("/tmp", "../../../etc/x").unwrap(), "/etc/x");
        assert_eq!(Vfs::resolve("/", "a//b/./c/..").unwrap(), "/a/b");
        let mut v = Vfs::drone();
        let big = vec![0u8; Vfs::MAX_BYTES];
        assert_eq!(v.write("/tmp/big", &big, false), Err(VfsError::NoSpace));
        v.write("/tmp/a", b"x", false).unwrap();
        v.rename("/tmp/a", "/data").unwrap();
        assert_eq!(v.read("/data/a").unwrap(), b"x");
        assert_eq!(v.write("/proc/mounts", b"", false), Err(VfsError::ReadOnly));
        v.remove("/data", true).unwrap();
        assert!(v.get("/data/video").is_none());
    }
}
