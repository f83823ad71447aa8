#!/usr/bin/env python3
"""Installs, removes or inspects the ADIS boot hook on an AR.Drone 2.0 over its telnet and FTP.

    install.py [--uninstall | --status] [--telnet-port N] [--ftp-port N] [--timeout S] DRONE_ADDR

Install: the hook (chroot-image/drone/hook.sh) goes up by FTP (the drone serves /data/video),
is moved to /data/adis/hook.sh over telnet (root shell, BusyBox 1.14), and one marked line is
appended to /etc/init.d/rcS to run it in the background at boot (rcS is saved once as
/data/adis/rcS.orig). Installing again changes nothing but the hook file. Uninstall removes the
line and /data/adis, leaving rcS as it was. Exit status 0 on success, 1 on any failure, with a
message that says what failed.
"""
import argparse
import ftplib
import io
import os
import re
import secrets
import socket
import sys
import time

HOOK_MARK = "# ADIS hook (chroot-image/install.sh)"
HOOK_LINE = f"[ -x /data/adis/hook.sh ] && /data/adis/hook.sh >/tmp/adis-hook.log 2>&1 &   {HOOK_MARK}"
RCS = "/etc/init.d/rcS"
FTP_ROOT = "/data/video"  # what the drone's FTP server serves
HOOK_SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "hook.sh")

IAC, DONT, DO, WONT, WILL, SB, SE = 255, 254, 253, 252, 251, 250, 240
ECHO, SGA = 1, 3


class DroneError(Exception):
    pass


class Shell:
    """A root shell on the drone's telnetd: runs one command at a time, returns (status, output)."""

    def __init__(self, addr, port, timeout):
        self.timeout = timeout
        try:
            self.sock = socket.create_connection((addr, port), timeout=timeout)
        except OSError as e:
            raise DroneError(
                f"cannot reach the drone's telnet at {addr}:{port}: {e.strerror or e} "
                "(is this computer on the drone's Wi-Fi network, and the address right?)"
            ) from None
        self.pending = b""
        self.text = ""
        status, out = self.run("echo ready")
        if status != 0 or out.strip() != "ready":
            raise DroneError(f"{addr}:{port} answered, but not like a shell: {out!r}")

    def _read(self, deadline):
        left = deadline - time.monotonic()
        if left <= 0:
            raise DroneError(f"the drone's shell did not answer within {self.timeout:.0f} s")
        self.sock.settimeout(left)
        try:
            data = self.sock.recv(4096)
        except socket.timeout:
            raise DroneError(f"the drone's shell did not answer within {self.timeout:.0f} s") from None
        except OSError as e:
            raise DroneError(f"telnet connection lost: {e}") from None
        if not data:
            raise DroneError("the drone closed the telnet connection")
        self._feed(data)

    def _feed(self, data):
        buf = self.pending + data
        self.pending = b""
        out = bytearray()
        i = 0
        while i < len(buf):
            b = buf[i]
            if b != IAC:
                out.append(b)
                i += 1
                continue
            if i + 1 >= len(buf):
                self.pending = buf[i:]
                break
            cmd = buf[i + 1]
            if cmd == IAC:
                out.append(IAC)
                i += 2
            elif cmd in (DO, DONT, WILL, WONT):
                if i + 2 >= len(buf):
                    self.pending = buf[i:]
                    break
                opt = buf[i + 2]
                if cmd == DO:
                    self.sock.sendall(bytes([IAC, WONT, opt]))
                elif cmd == WILL:
                    self.sock.sendall(bytes([IAC, DO if opt in (ECHO, SGA) else DONT, opt]))
                i += 3
            elif cmd == SB:
                end = buf.find(bytes([IAC, SE]), i + 2)
                if end < 0:
                    self.pending = buf[i:]
                    break
                i = end + 2
            else:
                i += 2
        self.text += out.decode("latin-1")

    def run(self, command):
        tok = secrets.token_hex(4)
        tmp = f"/tmp/adis-install.{tok}"
        # The markers are split by quotes on the command line, so the terminal's echo of the
        # line never matches them; only the output does.
        line = (
            f"{{ {command} ; }} >{tmp} 2>&1; echo ADIS{tok}''R$?; sed 's/^/ADIS{tok}'O'/' {tmp}; "
            f"rm -f {tmp}; echo ADIS{tok}''E\r\n"
        )
        self.sock.sendall(line.encode())
        deadline = time.monotonic() + self.timeout
        end = re.compile(rf"^ADIS{tok}E\r?$", re.M)
        while not end.search(self.text):
            self._read(deadline)
        upto = end.search(self.text).end()
        chunk, self.text = self.text[:upto], self.text[upto:]
        status, out = None, []
        for raw in chunk.splitlines():
            raw = raw.rstrip("\r")
            if raw.startswith(f"ADIS{tok}R"):
                status = int(raw[len(f"ADIS{tok}R"):] or 255)
            elif raw.startswith(f"ADIS{tok}O"):
                out.append(raw[len(f"ADIS{tok}O"):])
        if status is None:
            raise DroneError(f"no exit status for {command!r}")
        return status, "\n".join(out)

    def must(self, command, what):
        status, out = self.run(command)
        if status != 0:
            raise DroneError(f"{what} failed (exit {status}): {out.strip() or command}")
        return out

    def close(self):
        try:
            self.sock.sendall(b"exit\r\n")
        except OSError:
            pass
        self.sock.close()


def ftp_upload(addr, port, timeout, name, data):
    try:
        ftp = ftplib.FTP()
        ftp.connect(addr, port, timeout=timeout)
        ftp.login()
        ftp.storbinary(f"STOR {name}", io.BytesIO(data))
        ftp.quit()
    except (OSError, ftplib.Error, EOFError) as e:
        raise DroneError(
            f"cannot upload {name} to the drone's FTP at {addr}:{port}: {e} "
            "(the stock drone serves /data/video on port 21)"
        ) from None


def hook_lines(sh):
    out = sh.must(f"grep -c '{HOOK_MARK}' {RCS} || true", "reading rcS")
    try:
        return int(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        raise DroneError(f"cannot count hook lines in {RCS}: {out!r}") from None


def ensure_writable(sh):
    status, _ = sh.run(f"touch {RCS}")
    if status != 0:
        sh.must("mount -o remount,rw /", "remounting / read-write")
        sh.must(f"touch {RCS}", f"{RCS} is still not writable after remount")


def install(sh, args):
    sh.must(f"test -f {RCS}", f"no {RCS} on {args.addr}: is this an AR.Drone 2.0?")
    data = open(HOOK_SRC, "rb").read()
    ftp_upload(args.addr, args.ftp_port, args.timeout, "adis-hook.sh", data)
    size = sh.must(f"wc -c < {FTP_ROOT}/adis-hook.sh", "finding the uploaded hook").strip()
    if size != str(len(data)):
        raise DroneError(f"the uploaded hook has {size} bytes, not {len(data)}")
    sh.must(
        f"mkdir -p /data/adis && mv {FTP_ROOT}/adis-hook.sh /data/adis/hook.sh && chmod 755 /data/adis/hook.sh",
        "placing /data/adis/hook.sh",
    )
    n = hook_lines(sh)
    if n == 0:
        ensure_writable(sh)
        sh.must(f"test -f /data/adis/rcS.orig || cp {RCS} /data/adis/rcS.orig", "saving rcS")
        sh.must(f"echo '{HOOK_LINE}' >> {RCS}", f"adding the hook to {RCS}")
        print(f"install: hook added to {RCS} (saved as /data/adis/rcS.orig)")
    elif n == 1:
        print(f"install: {RCS} already runs the hook; hook file updated")
    else:
        raise DroneError(f"{RCS} has {n} ADIS hook lines; run --uninstall, then install")
    sh.must("sync", "sync")
    if hook_lines(sh) != 1 or sh.run("test -x /data/adis/hook.sh")[0] != 0:
        raise DroneError("the hook is not in place after installing")
    print(
        f"install: done. Plug in the ADIS stick and restart the drone: it joins the lab network "
        f"and starts adis-fw (log in /tmp/adis-boot.log and /tmp/adis-fw.log on the drone)."
    )


def uninstall(sh, args):
    n = hook_lines(sh)
    if n:
        ensure_writable(sh)
        sh.must(
            f"grep -v '{HOOK_MARK}' {RCS} > /tmp/rcS.adis && cat /tmp/rcS.adis > {RCS} && rm -f /tmp/rcS.adis",
            f"removing the hook from {RCS}",
        )
    sh.must(f"rm -rf /data/adis {FTP_ROOT}/adis-hook.sh && sync", "removing /data/adis")
    if hook_lines(sh) != 0:
        raise DroneError(f"{RCS} still runs the hook")
    print(f"uninstall: done ({n} hook line(s) removed); the drone boots as stock")


def status(sh, args):
    n = hook_lines(sh)
    hook = sh.run("test -x /data/adis/hook.sh")[0] == 0
    mounted = sh.run("grep -q ' /data/video/usb ' /proc/mounts")[0] == 0
    running = sh.run("pidof adis-fw")[0] == 0
    print(f"hook in {RCS}: {'yes' if n == 1 else 'no' if n == 0 else f'{n} lines (broken)'}")
    print(f"hook file /data/adis/hook.sh: {'yes' if hook else 'no'}")
    print(f"stick mounted on /data/video/usb: {'yes' if mounted else 'no'}")
    print(f"adis-fw running: {'yes' if running else 'no'}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("addr", metavar="DRONE_ADDR", help="the drone's address, e.g. 192.168.1.1")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--uninstall", action="store_true", help="remove the hook")
    g.add_argument("--status", action="store_true", help="show what is installed and running")
    p.add_argument("--telnet-port", type=int, default=23)
    p.add_argument("--ftp-port", type=int, default=21)
    p.add_argument("--timeout", type=float, default=10.0, help="seconds per step (default 10)")
    args = p.parse_args()
    for name in ("telnet_port", "ftp_port"):
        if not 0 < getattr(args, name) < 65536:
            p.error(f"--{name.replace('_', '-')} must be 1..65535")
    if args.timeout <= 0:
        p.error("--timeout must be positive")
    try:
        sh = Shell(args.addr, args.telnet_port, args.timeout)
        try:
            (uninstall if args.uninstall else status if args.status else install)(sh, args)
        finally:
            sh.close()
    except DroneError as e:
        print(f"install.sh: {e}", file=sys.stderr)
        sys.exit(1)
    except OSError as e:
        print(f"install.sh: {e}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
