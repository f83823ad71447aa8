#!/usr/bin/env python3
"""The chroot and the boot scripts of the ADIS USB image, from a lab file.

Called by chroot-image/build.sh:

    mkroot.py --check [--new-key] LAB.toml       validate the whole lab file (and find its key);
                                                 prints the drone id; exit 2 on any mistake
    mkroot.py [--new-key] LAB.toml ROOT_DIR      validate, then write the chroot into ROOT_DIR

The chroot: ROOT_DIR/etc/adis (the firmware's configuration and the lab key), the minimal /etc
files, /tmp (1777) and ROOT_DIR/boot/adis-boot.sh (the boot script the drone's own BusyBox sh
runs). The lab key comes from [link] key_file (a file of 64 hex digits, relative to the lab
file, like the host's lab.key) or [link] key_hex; with neither, the build is refused unless
--new-key is given, which writes a new random key to the key file (key_file, or LAB.key beside
the lab file), never over an existing one.
"""
import argparse, difflib, ipaddress, math, os, secrets, sys, tomllib

def network_boot(net, drone):
    """The boot script's lines that join the lab network (BusyBox sh on the drone)."""
    return f"""# Managed mode on the lab network, reserved address, keep-alive (the chip freezes without it).
ifconfig ath0 down
iwconfig ath0 mode managed essid "{net['ssid']}"
ifconfig ath0 {drone['address']} netmask {net['netmask']} up
route add default gw {net['gateway']}
wmiconfig -i ath0 --setkeepalive 1
"""


HEX = set("0123456789abcdefABCDEF")


class Lab:
    """A lab file's mistakes, collected: each names the file, the key and what is expected."""

    def __init__(self, path):
        self.path = path
        self.errors = []

    def error(self, where, what):
        self.errors.append(f"{self.path}: {where}: {what}")

    def known_keys(self, where, table, known):
        """Unknown keys are errors: a typo (`adress`) must not be silently ignored."""
        for k in table:
            if k not in known:
                near = difflib.get_close_matches(k, known, n=1)
                hint = f" (did you mean {near[0]}?)" if near else ""
                self.error(f"{where} {k}", f"unknown key{hint}; expected one of: {', '.join(known)}")

    def string(self, where, v, non_empty=False):
        if not isinstance(v, str):
            self.error(where, f"expected a string, got {q(v)}")
            return None
        if non_empty and not v:
            self.error(where, "expected a non-empty string")
            return None
        return v

    def ipv4(self, where, v):
        if isinstance(v, str):
            try:
                ipaddress.IPv4Address(v)
                return v
            except ValueError:
                pass
        self.error(where, f'expected a dotted IPv4 address like "192.168.50.10", got {q(v)}')
        return None


def q(v):
    """A value as TOML writes it (strings in double quotes)."""
    if isinstance(v, str):
        return toml_str(v)
    if isinstance(v, bool):
        return str(v).lower()
    return repr(v)


def is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def validate_network(lab, net):
    """[network]: the keys the boot script and the firmware's configuration use today."""
    lab.known_keys("[network]", net, ["ssid", "netmask", "gateway", "host"])
    for k in ["ssid", "netmask", "gateway", "host"]:
        if k not in net:
            lab.error(f"[network] {k}", "missing")
    if "ssid" in net:
        lab.string("[network] ssid", net["ssid"], non_empty=True)
    for k in ["netmask", "gateway", "host"]:
        if k in net:
            lab.ipv4(f"[network] {k}", net[k])


def validate_drone(lab, drone, host):
    """[drone]: the ranges the firmware accepts (drone-fw/src/runtime/config.rs: drone_id and
    marker ids are u16, 1 to 8 marker ids)."""
    lab.known_keys("[drone]", drone, ["id", "address", "marker_ids", "marker_height_m", "controller"])
    for k in ["id", "address", "marker_ids"]:
        if k not in drone:
            lab.error(f"[drone] {k}", "missing")
    if "id" in drone and not (is_int(drone["id"]) and 1 <= drone["id"] <= 65534):
        lab.error("[drone] id", f"expected an integer 1..=65534, got {q(drone['id'])}")
    if "address" in drone:
        a = lab.ipv4("[drone] address", drone["address"])
        if a is not None and a == host:
            lab.error("[drone] address", f"is the host's address ([network] host = {q(host)}): expected the drone's own")
    if "marker_ids" in drone:
        ids = drone["marker_ids"]
        if not isinstance(ids, list) or not 1 <= len(ids) <= 8:
            lab.error("[drone] marker_ids", f"expected a list of 1 to 8 marker ids, got {q(ids)}")
        else:
            for i in ids:
                if not (is_int(i) and 0 <= i <= 65535):
                    lab.error("[drone] marker_ids", f"expected integers 0..=65535, got {q(i)}")
            dup = sorted({i for i in ids if ids.count(i) > 1}, key=str)
            if dup:
                lab.error("[drone] marker_ids", f"expected each id once, got {', '.join(map(str, dup))} more than once")
    if "marker_height_m" in drone:
        h = drone["marker_height_m"]
        if not (isinstance(h, (int, float)) and not isinstance(h, bool) and math.isfinite(h) and 0 <= h <= 1):
            lab.error("[drone] marker_height_m", f"expected a number of metres 0 to 1, got {q(h)}")
    if "controller" in drone:
        lab.string("[drone] controller", drone["controller"])


def key_path_of(lab_path, link):
    """The lab key file: [link] key_file (relative to the lab file), else LAB.key beside it."""
    base = os.path.dirname(os.path.abspath(lab_path))
    if isinstance(link.get("key_file"), str) and link["key_file"]:
        return os.path.join(base, link["key_file"]), True
    name = os.path.splitext(os.path.basename(lab_path))[0] + ".key"
    return os.path.join(base, name), False


def shown(path):
    """A path as the user would type it (relative to the working directory when inside it)."""
    rel = os.path.relpath(path)
    return path if rel.startswith("..") else rel


def validate_link(lab, link, new_key):
    """[link]: where the key comes from. Returns ("hex", key), ("file", path, key) or
    ("new", path); None after an error."""
    lab.known_keys("[link]", link, ["key_hex", "key_file"])
    key_hex = link.get("key_hex", "")
    if lab.string("[link] key_hex", key_hex) is None:
        return None
    if "key_file" in link and lab.string("[link] key_file", link["key_file"], non_empty=True) is None:
        return None
    path, named = key_path_of(lab.path, link)
    if key_hex:
        if named:
            lab.error("[link]", "expected key_hex or key_file, not both")
            return None
        if new_key:
            lab.error("[link] key_hex", "is set: --new-key makes a key only for a lab without one")
            return None
        if len(key_hex) != 64 or not set(key_hex) <= HEX:
            lab.error("[link] key_hex", f"expected 64 hex digits, got {len(key_hex)} characters")
            return None
        return ("hex", key_hex.lower())
    if os.path.lexists(path):
        if new_key:
            lab.error("[link] key_file" if named else "[link]",
                      f"--new-key: {shown(path)} exists; refusing to overwrite it (drop --new-key to use it)")
            return None
        if not named:
            lab.error("[link]", f"no key_hex or key_file, but {shown(path)} exists (from --new-key?): "
                      f"set key_file = {q(os.path.basename(path))} in [link] to use it")
            return None
        try:
            st = os.stat(path)
            text = open(path, encoding="ascii").read() if os.path.isfile(path) else None
        except (OSError, UnicodeDecodeError) as e:
            lab.error("[link] key_file", f"cannot read {shown(path)}: {getattr(e, 'strerror', None) or e}")
            return None
        key = (text or "").strip()
        if text is None or len(key) != 64 or not set(key) <= HEX:
            lab.error("[link] key_file", f"{shown(path)}: expected a file holding 64 hex digits (like the host's lab.key)")
            return None
        if st.st_mode & 0o044:
            print(f"build.sh: warning: the lab key {shown(path)} is readable by others "
                  f"(mode {st.st_mode & 0o777:03o}): chmod 600 {shown(path)}", file=sys.stderr)
        return ("file", path, key.lower())
    if new_key:
        if not os.access(os.path.dirname(path), os.W_OK):
            lab.error("[link]", f"--new-key: cannot write {shown(path)}")
            return None
        return ("new", path)
    if named:
        lab.error("[link] key_file", f"{shown(path)} does not exist: put the lab's key there (64 hex digits, "
                  "the host's lab.key), or give --new-key to write a new key there")
    else:
        lab.error("[link]", "no lab key: set key_file = \"FILE\" (64 hex digits, relative to the lab file; "
                  "the host's lab.key) or key_hex, or give --new-key to write a new key to "
                  f"{shown(path)}")
    return None


def check(path, new_key):
    """The whole lab file, validated. Exits 2 with every mistake listed; returns (lab, key source)."""
    lab = Lab(path)
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except OSError as e:
        sys.exit(print(f"{path}: cannot read the lab file: {e.strerror}", file=sys.stderr) or 2)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        sys.exit(print(f"{path}: not a valid TOML file: {e}", file=sys.stderr) or 2)
    sections = ["network", "drone", "link"]
    for k, v in doc.items():
        if k not in sections:
            near = difflib.get_close_matches(k, sections, n=1)
            hint = f" (did you mean [{near[0]}]?)" if near else ""
            lab.error(f"[{k}]" if isinstance(v, dict) else k,
                      f"unknown {'section' if isinstance(v, dict) else 'key'}{hint}; expected the sections [network], [drone], [link]")
        elif not isinstance(v, dict):
            lab.error(k, f"expected a section [{k}], got a value")
    for k in ["network", "drone"]:
        if k not in doc:
            lab.error(f"[{k}]", "missing section")
    net = doc.get("network") if isinstance(doc.get("network"), dict) else {}
    drone = doc.get("drone") if isinstance(doc.get("drone"), dict) else {}
    link = doc.get("link") if isinstance(doc.get("link"), dict) else {}
    validate_network(lab, net)
    validate_drone(lab, drone, net.get("host"))
    key = validate_link(lab, link, new_key)
    if lab.errors:
        for e in lab.errors:
            print(e, file=sys.stderr)
        sys.exit(2)
    return doc, key


def toml_str(s):
    """A TOML basic string."""
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def new_key_file(path):
    """A new random key in a new file (0600), never over an existing one."""
    key = secrets.token_hex(32)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        sys.exit(print(f"build.sh: --new-key: {shown(path)} exists; refusing to overwrite it", file=sys.stderr) or 2)
    with os.fdopen(fd, "w") as f:
        f.write(key + "\n")
    os.chmod(path, 0o600)
    return key


def write_root(lab_path, doc, source, root):
    net, drone = doc["network"], doc["drone"]
    if source[0] == "hex":
        key = source[1]
        said = f"build.sh: lab key from [link] key_hex in {lab_path} (starts {key[:8]})"
    elif source[0] == "file":
        key = source[2]
        said = f"build.sh: lab key from {shown(source[1])} (starts {key[:8]})"
    else:
        key = new_key_file(source[1])
        said = (f"build.sh: --new-key: a new lab key in {shown(source[1])} (starts {key[:8]}); the host "
                "needs the same file (adis ... --key FILE)")
        if key_path_of(lab_path, doc.get("link", {}))[1] is False:
            said += f"; set key_file = {q(os.path.basename(source[1]))} in [link] of {lab_path} to build with it again"
    for d in ["bin", "etc/adis", "dev", "tmp", "var/adis", "boot", "proc"]:
        os.makedirs(f"{root}/{d}", exist_ok=True)
    os.chmod(f"{root}/tmp", 0o1777)  # mke2fs -d copies the modes
    ids = ", ".join(str(i) for i in drone["marker_ids"])
    ctl = drone.get("controller", "")
    open(f"{root}/etc/adis/adis-fw.toml", "w").write(f"""# Generated by chroot-image/build.sh from {os.path.basename(lab_path)}
drone_id = {drone['id']}
marker_ids = [{ids}]
marker_height_m = {float(drone.get('marker_height_m', 0.0))}
{f'controller = {toml_str(ctl)}' if ctl else ''}
[drone]
address = "127.0.0.1"
[link]
key_file = "lab.key"
telemetry_to = ["{net['host']}:5571"]
[console]
# Every interface: the console is reached over the lab Wi-Fi, after a login from the lab key
# (docs/security.md, "Console"; adis console DRONE --key lab.key).
listen = "0.0.0.0:2323"
""")
    fd = os.open(f"{root}/etc/adis/lab.key", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key + "\n")
    os.chmod(f"{root}/etc/adis/lab.key", 0o600)
    open(f"{root}/etc/passwd", "w").write("root:x:0:0:root:/:/bin/sh\n")
    open(f"{root}/etc/group", "w").write("root:x:0:\n")
    open(f"{root}/etc/hosts", "w").write(f"127.0.0.1 localhost\n{net['host']} adis-host\n")
    # Boot hook, run by the drone's own BusyBox 1.14 sh (not in the chroot: the image has no shell).
    open(f"{root}/boot/adis-boot.sh", "w").write(f"""#!/bin/sh
# ADIS boot hook: mount the stick, join the lab network, start adis-fw in the chroot.
# Run at boot by the hook chroot-image/install.sh puts on the drone (/data/adis/hook.sh), or by
# hand; logs to /tmp/adis-boot.log.
# The stick: partition 1 (/dev/sda1, as build.sh writes it) or, without a partition table, the
# filesystem on the whole device (/dev/sda).
# The ADIS_* variables exist for the tests (a fake drone without root); the drone sets none
# (ADIS_STICK: the partition, as ADIS_PART, for the tests written before the whole-device case).
PART=${{ADIS_PART:-${{ADIS_STICK:-/dev/sda1}}}}
DISK=${{ADIS_DISK:-/dev/sda}}
MNT=${{ADIS_MNT:-/data/video/usb}}
MOUNTS=${{ADIS_MOUNTS:-/proc/mounts}}
exec >>${{ADIS_LOG:-/tmp/adis-boot.log}} 2>&1
echo "adis: boot hook"
there() {{ [ -b $1 ] || [ -f $1 ]; }}
mkdir -p $MNT
if ! grep -q " $MNT " $MOUNTS; then
  i=0
  while ! there $PART && ! there $DISK && [ $i -lt 20 ]; do sleep 1; i=$((i+1)); done
  # A partitioned stick shows its disk a moment before its partition.
  i=0
  while ! there $PART && there $DISK && [ $i -lt 2 ]; do sleep 1; i=$((i+1)); done
  if there $PART; then STICK=$PART; echo "adis: stick $STICK (partition 1)"
  elif there $DISK; then STICK=$DISK; echo "adis: stick $STICK (filesystem on the whole device)"
  else echo "adis: no stick at $PART or $DISK"; exit 1; fi
  mount -t ext2 $STICK $MNT || {{ echo "adis: cannot mount $STICK"; exit 1; }}
fi
grep -q " $MNT/proc " $MOUNTS || mount -t proc proc $MNT/proc
if pidof adis-fw >/dev/null; then echo "adis: adis-fw already running"; exit 0; fi
# Let the stock start-up finish (wifi_setup.sh, then program.elf) before taking over the Wi-Fi.
i=0
while ! pidof program.elf >/dev/null && [ $i -lt 60 ]; do sleep 1; i=$((i+1)); done
{network_boot(net, drone)}chroot $MNT /bin/adis-fw --config /etc/adis/adis-fw.toml >>${{ADIS_FW_LOG:-/tmp/adis-fw.log}} 2>&1 &
echo "adis: adis-fw started"
""")
    os.chmod(f"{root}/boot/adis-boot.sh", 0o755)
    print(said, file=sys.stderr)


def main():
    p = argparse.ArgumentParser(description="The ADIS chroot from a lab file (see chroot-image/build.sh).")
    p.add_argument("--check", action="store_true", help="validate the lab file only; print the drone id")
    p.add_argument("--quiet", action="store_true", help="with --check: errors only")
    p.add_argument("--new-key", action="store_true", help="make a new lab key (never over an existing file)")
    p.add_argument("lab")
    p.add_argument("root", nargs="?")
    a = p.parse_args()
    if not a.check and a.root is None:
        p.error("give ROOT_DIR, or --check")
    doc, source = check(a.lab, a.new_key)
    if a.check:
        if a.quiet:
            pass
        elif source[0] == "hex":
            print(f"build.sh: lab key from [link] key_hex in {a.lab} (starts {source[1][:8]})", file=sys.stderr)
        elif source[0] == "file":
            print(f"build.sh: lab key from {shown(source[1])} (starts {source[2][:8]})", file=sys.stderr)
        else:
            print(f"build.sh: --new-key: the build writes a new lab key to {shown(source[1])}", file=sys.stderr)
        print(doc["drone"]["id"])
    else:
        write_root(a.lab, doc, source, a.root)


if __name__ == "__main__":
    main()
