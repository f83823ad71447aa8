"""Reads a simulated drone's video on TCP 5555 as an AR.Drone 2.0 client does and decodes it
with PyAV (FFmpeg's H.264 decoder): strips the PaVE headers (parsed here with `struct`, from the
SDK's parrot_video_encapsulation_t, not with our Rust code), decodes every payload, reads the
frame counter the simulator draws in the top row (32 squares of 16 x 16, MSB first) and prints
one JSON summary per phase.

usage: pave_video_check.py IP VIDEO_PORT AT_PORT [FRAMES]

Phase 1 reads FRAMES frames (default 30) of the default stream; phase 2 sends
AT*CONFIG video:codec_fps 15 and video:video_codec 131 (H264_720P) and reads 8 frames of the new
size. Bounded: a 20 s socket timeout, at most 64 MB of bytes read.
"""

import json
import socket
import struct
import sys
import time

import av
import numpy as np

PAVE = struct.Struct("<4sBBHIHHHHIIBBBBIIHBBBB2sI12s")
assert PAVE.size == 64


class Reader:
    def __init__(self, sock):
        self.sock = sock
        self.buf = b""
        self.total = 0

    def take(self, n):
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise EOFError("the drone closed the video socket")
            self.total += len(chunk)
            if self.total > 64 << 20:
                raise RuntimeError("more than 64 MB read")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def frame(self):
        f = PAVE.unpack(self.take(64))
        h = dict(
            signature=f[0].decode("latin1"), version=f[1], codec=f[2], header_size=f[3],
            payload_size=f[4], encoded=[f[5], f[6]], display=[f[7], f[8]], frame_number=f[9],
            timestamp_ms=f[10], frame_type=f[13], control=f[14], header1_size=f[20],
            header2_size=f[21],
        )
        if h["signature"] != "PaVE":
            raise ValueError("bad signature %r" % h["signature"])
        self.take(h["header_size"] - 64)
        return h, self.take(h["payload_size"])


def counter(img):
    """The frame number drawn in the top row of a decoded luma plane."""
    n = 0
    for k in range(32):
        n = (n << 1) | int(img[8, 16 * k + 8] > 128)
    return n


def phase(reader, codec, count, want_size):
    out = dict(frames=0, errors=[], sizes=[], pave_numbers=[], counters=[], timestamps_ms=[],
               frame_types=[], codecs=[], first_nal_types=[], headers=[])
    while out["frames"] < count:
        h, payload = reader.frame()
        if want_size is not None and h["display"] != want_size:
            continue  # frames of the previous mode still in flight
        if not out["headers"]:
            out["headers"] = [h["header1_size"], h["header2_size"], h["header_size"], h["version"],
                              h["encoded"]]
        # The NAL unit types in the payload (Annex B start codes): SPS 7, PPS 8, IDR 5.
        nals = [payload[i + 4] & 0x1F for i in range(len(payload) - 4)
                if payload[i:i + 4] == b"\x00\x00\x00\x01"][:3]
        try:
            frames = codec.decode(av.Packet(payload))
        except Exception as e:  # noqa: BLE001 - reported, the test asserts none
            out["errors"].append(str(e))
            frames = []
        for fr in frames:
            y = fr.to_ndarray(format="gray")
            out["sizes"].append([fr.width, fr.height])
            out["counters"].append(counter(y))
            out["frames"] += 1
            out["pave_numbers"].append(h["frame_number"])
            out["timestamps_ms"].append(h["timestamp_ms"])
            out["frame_types"].append(h["frame_type"])
            out["codecs"].append(h["codec"])
            out["first_nal_types"].append(nals)
    return out


def main():
    ip, port, at_port = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    count = int(sys.argv[4]) if len(sys.argv) > 4 else 30
    sock = socket.create_connection((ip, port), timeout=20)
    reader = Reader(sock)
    codec = av.CodecContext.create("h264", "r")
    p1 = phase(reader, codec, count, None)
    p1["phase"] = "default"
    print(json.dumps(p1), flush=True)
    at = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    seq = 1
    for key, value in [("video:codec_fps", "15"), ("video:video_codec", "131")]:
        at.sendto(('AT*CONFIG=%d,"%s","%s"\r' % (seq, key, value)).encode(), (ip, at_port))
        seq += 1
        time.sleep(0.05)
    p2 = phase(reader, codec, 8, [1280, 720])
    p2["phase"] = "720p15"
    print(json.dumps(p2), flush=True)


if __name__ == "__main__":
    main()
