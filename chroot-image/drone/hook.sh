#!/bin/sh
# ADIS hook, installed on the drone by chroot-image/install.sh and run at boot from
# /etc/init.d/rcS (in the background, logging to /tmp/adis-hook.log). Without the ADIS stick the
# drone boots as stock: this waits up to 20 s for the stick, mounts it and hands over to the
# stick's own boot script, which holds the lab's settings (rebuild and rewrite the stick to change
# them; no reinstall needed). The stick: partition 1 (/dev/sda1: the image build.sh writes has a
# partition table) or, on a stick without one, the filesystem on the whole device (/dev/sda).
# Remove it with chroot-image/install.sh --uninstall DRONE_ADDR.
PART=/dev/sda1
DISK=/dev/sda
MNT=/data/video/usb
i=0
while [ ! -b $PART ] && [ ! -b $DISK ] && [ $i -lt 20 ]; do sleep 1; i=$((i+1)); done
# A partitioned stick shows its disk a moment before its partition.
i=0
while [ ! -b $PART ] && [ -b $DISK ] && [ $i -lt 2 ]; do sleep 1; i=$((i+1)); done
if [ -b $PART ]; then STICK=$PART; echo "adis hook: stick $STICK (partition 1)"
elif [ -b $DISK ]; then STICK=$DISK; echo "adis hook: stick $STICK (filesystem on the whole device)"
else echo "adis hook: no stick at $PART or $DISK: stock boot"; exit 0; fi
mkdir -p $MNT
if ! grep -q " $MNT " /proc/mounts; then
  mount -t ext2 $STICK $MNT || { echo "adis hook: cannot mount $STICK (ext2)"; exit 1; }
fi
if [ -x $MNT/boot/adis-boot.sh ]; then exec $MNT/boot/adis-boot.sh; fi
echo "adis hook: $STICK holds no ADIS image (no boot/adis-boot.sh): stock boot"
