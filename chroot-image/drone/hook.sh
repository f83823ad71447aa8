#!/bin/sh
# ADIS hook, installed on the drone by chroot-image/install.sh and run at boot from
# /etc/init.d/rcS (in the background). Without the ADIS stick the drone boots as stock: this waits
# up to 20 s for the stick, mounts it and hands over to the stick's own boot script, which holds
# the lab's settings (rebuild and rewrite the stick to change them; no reinstall needed).
# Remove it with chroot-image/install.sh --uninstall DRONE_ADDR.
STICK=/dev/sda1
MNT=/data/video/usb
i=0
while [ ! -b $STICK ] && [ $i -lt 20 ]; do sleep 1; i=$((i+1)); done
if [ ! -b $STICK ]; then echo "adis hook: no stick at $STICK: stock boot"; exit 0; fi
mkdir -p $MNT
if ! grep -q " $MNT " /proc/mounts; then
  mount -t ext2 $STICK $MNT || { echo "adis hook: cannot mount $STICK (ext2)"; exit 1; }
fi
if [ -x $MNT/boot/adis-boot.sh ]; then exec $MNT/boot/adis-boot.sh; fi
echo "adis hook: $STICK holds no ADIS image (no boot/adis-boot.sh): stock boot"
