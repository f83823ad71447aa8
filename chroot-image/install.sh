#!/usr/bin/env bash
# Installs (or removes) the ADIS boot hook on an AR.Drone 2.0, over the drone's own telnet (23)
# and FTP (21) servers; run from a computer on the drone's Wi-Fi network.
#
#   chroot-image/install.sh DRONE_ADDR               install (idempotent)
#   chroot-image/install.sh --uninstall DRONE_ADDR   remove, leaving the drone as stock
#   chroot-image/install.sh --status DRONE_ADDR      what is installed and running
#
# Options: --telnet-port N, --ftp-port N, --timeout SECS. Needs only python3.
exec python3 "$(dirname "$0")/drone/install.py" "$@"
