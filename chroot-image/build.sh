#!/usr/bin/env bash
# Builds the ADIS USB image for an AR.Drone 2.0:
#   chroot-image/out/adis-fw       the static ARM firmware (stripped; adis-fw.debug keeps symbols)
#   chroot-image/out/adis-usb.img  an ext2 filesystem holding the chroot and the boot scripts
# With --soft-float (armv7-unknown-linux-musleabi) the same go to chroot-image/out/soft-float/.
# On a fresh Debian 12 machine it installs what it needs (Debian's Rust 1.96 with its std
# source, the ARM cross linker and musl, e2fsprogs, qemu-user for the tests). No root needed for
# the image itself (mke2fs -d, then debugfs for the device nodes); apt needs root.
#
# usage: chroot-image/build.sh [--lab LAB.toml] [--soft-float]
set -euo pipefail
cd "$(dirname "$0")/.."
lab=chroot-image/lab.example.toml
target=armv7-unknown-linux-musleabihf
out=chroot-image/out
while (($#)); do
  case $1 in
    --lab) lab=$2; shift 2 ;;
    --soft-float) target=armv7-unknown-linux-musleabi; out=chroot-image/out/soft-float; shift ;;
    -h|--help) sed -n 2,11p "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)"; exit 2 ;;
  esac
done
[[ -f $lab ]] || { echo "no lab file $lab"; exit 1; }
case $target in
  *hf) gcc=arm-linux-gnueabihf-gcc; arch=armhf; triple=arm-linux-musleabihf; shim=target/arm-shim ;;
  *) gcc=arm-linux-gnueabi-gcc; arch=armel; triple=arm-linux-musleabi; shim=target/arm-shim-sf ;;
esac

# 1. Toolchain (idempotent).
SUDO=""; [[ $(id -u) -eq 0 ]] || SUDO=sudo
need=()
have() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
for p in rustc-web cargo-web rust-web-src gcc-arm-linux-gnueabihf gcc-arm-linux-gnueabi qemu-user file e2fsprogs python3; do
  have "$p" || need+=("$p")
done
have "musl-dev:$arch" || need+=("musl-dev:$arch")
if ((${#need[@]})); then
  echo "build.sh: installing ${need[*]}"
  dpkg --print-foreign-architectures | grep -qx "$arch" || $SUDO dpkg --add-architecture "$arch"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

# 2. The firmware. std's unwind wants libunwind.a; GCC's libgcc_eh.a has the same ARM EHABI
#    functions (and unwinds: the fw profile has panic = "unwind", so that the flight core
#    catches a controller's panic). Debian's rustc (not rustup's) matches rust-web-src.
mkdir -p "$shim"
cp "$($gcc -print-file-name=libgcc_eh.a)" "$shim/libunwind.a"
start=$(date +%s.%N)
PATH=/usr/bin:$PATH RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1 CARGO_TARGET_DIR=target/arm \
  /usr/bin/cargo build --locked --profile fw --target "$target" -Zbuild-std=std,panic_unwind \
  -p adis-controllers --bin adis-fw
end=$(date +%s.%N)
mkdir -p "$out"
${gcc%-gcc}-strip -o "$out/adis-fw" "target/arm/$target/fw/adis-fw"
# The unstripped binary (same code, with symbols) for gdb and the fault-injection test.
cp "target/arm/$target/fw/adis-fw" "$out/adis-fw.debug"
file "$out/adis-fw" | grep -q "ARM, EABI5.*statically linked" || { echo "not a static ARM EABI5 binary"; exit 1; }
printf 'build.sh: adis-fw %s bytes (%s), built in %.1f s\n' "$(stat -c %s "$out/adis-fw")" "$target" "$(echo "$end - $start" | bc 2>/dev/null || python3 -c "print($end-$start)")"

# 3. The chroot and the boot scripts, from the lab file.
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
# WPA2: static wpa_supplicant and wpa_cli from Debian's source package, cached (wpa_supplicant.sh).
bash chroot-image/wpa_supplicant.sh "$gcc" "$out"
install -D -m 755 -t "$root/bin" "$out/wpa_supplicant" "$out/wpa_cli"
python3 chroot-image/mkroot.py "$lab" "$root"
cp "$out/adis-fw" "$root/bin/adis-fw"
chmod 755 "$root/bin/adis-fw"
img=$out/adis-usb.img
rm -f "$img"
mke2fs -q -t ext2 -L ADIS -d "$root" "$img" 32M
# Device nodes without root: debugfs writes them into the image (std reads /dev/urandom when
# the kernel has no getrandom, as 2.6.32 has not).
debugfs -w -f - "$img" >/dev/null 2>&1 <<'DEBUGFS'
cd /dev
mknod null c 1 3
mknod zero c 1 5
mknod urandom c 1 9
sif null mode 020666
sif zero mode 020666
sif urandom mode 020666
DEBUGFS
printf 'build.sh: %s (%s bytes); write it to a stick with: sudo dd if=%s of=/dev/sdX bs=4M conv=fsync\n' "$img" "$(stat -c %s "$img")" "$img"
