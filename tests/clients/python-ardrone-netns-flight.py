"""Flies take-off, hover and land with the PyPI `ardrone` 0.2.1 client (fkmclane/python-ardrone,
the one that binds ('', 5554) on the client's machine) against the drone at argv[2], with the
package's sources at argv[1] (its video module is a C extension for an old FFmpeg: a stub
stands in for it, only the navdata and AT code paths are exercised). Prints one JSON line of what
the client saw. Run by tests/it/sim_netns.rs against `adis sim --netns` and plain `adis sim`."""
import json
import sys
import time
import types

sys.path.insert(0, sys.argv[1])
video = types.ModuleType("ardrone.video")


class DecodeError(Exception):
    pass


video.DecodeError = DecodeError
video.decode = lambda data: (_ for _ in ()).throw(DecodeError())
sys.modules["ardrone.video"] = video

import ardrone  # noqa: E402

# `import ardrone.video` in the client finds the stub in sys.modules but does not make it an
# attribute of the package: without this, the first video frame (the simulator streams on
# 5555) ends the client's network process with an AttributeError.
ardrone.video = video

host = sys.argv[2]
drone = ardrone.ARDrone(host)
seen = {"samples": 0, "states": [], "max_altitude_mm": 0, "network_process_alive": True}


def watch(seconds, keepalive=None):
    # The client's own watchdog sends `AT*COMWDG=seq,` (a trailing comma: malformed for the
    # simulator), so the flight keeps the link alive with the client's hover() PCMD, as a
    # control loop would.
    end = time.time() + seconds
    next_keepalive = 0.0
    while time.time() < end:
        if keepalive and time.time() >= next_keepalive:
            keepalive()
            next_keepalive = time.time() + 0.2
        if not drone.network_process.is_alive():
            seen["network_process_alive"] = False
            seen["network_process_exitcode"] = drone.network_process.exitcode
            return
        demo = drone.navdata.get("demo") if drone.navdata else None
        if demo:
            seen["samples"] += 1
            major = demo["ctrl_state"] >> 16
            if not seen["states"] or seen["states"][-1] != major:
                seen["states"].append(major)
            seen["max_altitude_mm"] = max(seen["max_altitude_mm"], demo["altitude"])
            seen["fly_bit"] = drone.navdata["state"]["fly"]
        time.sleep(0.03)


watch(1.5)
if seen["network_process_alive"]:
    drone.takeoff()
    watch(6.0, drone.hover)
    watch(2.0, drone.hover)
    drone.land()
    watch(5.0, drone.land)
drone.halt()
print(json.dumps(seen), flush=True)
