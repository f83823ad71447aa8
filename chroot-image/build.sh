#!/usr/bin/env bash
# Builds the ADIS USB image for an AR.Drone 2.0 from a lab file:
#   chroot-image/out/adis-fw               the static ARM firmware (stripped; adis-fw.debug keeps symbols)
#   chroot-image/out/wpa_supplicant, wpa_cli  static ARM, from Debian's wpa source package
#                                          (chroot-image/wpa_supplicant.sh, cached in target/wpa)
#   chroot-image/out/adis-usb-<id>.img     a disk image for drone <id> ([drone] id): an MBR (msdos)
#                                          partition table, partition 1 (type 83, from 1 MiB, 32 MiB)
#                                          an ext2 filesystem (label ADIS) holding the chroot and the
#                                          boot scripts; the drone sees it as /dev/sda1
# With --soft-float (armv7-unknown-linux-musleabi) the same go to chroot-image/out/soft-float/.
# The lab file is checked first, whole (unknown keys, ranges, the key): exit 2 on a mistake,
# before anything is built. The lab key: [link] key_file (relative to the lab file) or key_hex;
# with neither the build is refused unless --new-key, which writes a new random key to the key
# file (key_file, else LAB.key beside LAB.toml; mode 0600, never over an existing file). The
# generated configuration is then checked by the ARM firmware itself (qemu-arm --check-config).
# On a fresh Debian 12 machine it installs what it needs (Debian's Rust 1.96 with its std source,
# the ARM cross linker and musl, e2fsprogs, fdisk, qemu-user; wpa's source package). No root needed for the image
# itself (mke2fs -d, debugfs for the device nodes, sfdisk on the file); apt needs root.
#
# usage: chroot-image/build.sh [--lab LAB.toml] [--soft-float] [--out IMG] [--new-key] [--check]
#   --lab LAB.toml  the lab file (default chroot-image/lab.example.toml)
#                   (--lab and --out paths are relative to the current directory)
#   --out IMG       the image's path (default chroot-image/out[/soft-float]/adis-usb-<id>.img)
#   --new-key       make a new lab key (see above)
#   --check         check the lab file only, build nothing
#   --also-soft-float  compile adis-fw for the soft-float target too, in the same cargo run
#                   (the two link-time optimisations overlap on two cores); a --soft-float
#                   build.sh after it finds the firmware built
set -euo pipefail
caller=$PWD
cd "$(dirname "$0")/.."
lab=chroot-image/lab.example.toml
target=armv7-unknown-linux-musleabihf
out=chroot-image/out
img=""
new_key=()
check_only=0
also_sf=0
while (($#)); do
  case $1 in
    --lab) lab=${2:?--lab needs a file}; shift 2 ;;
    --out) img=${2:?--out needs a path}; shift 2 ;;
    --soft-float) target=armv7-unknown-linux-musleabi; out=chroot-image/out/soft-float; shift ;;
    --new-key) new_key=(--new-key); shift ;;
    --check) check_only=1; shift ;;
    --also-soft-float) also_sf=1; shift ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d;s/^# \{0,1\}//'; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
# --lab and --out relative to where build.sh was started (the defaults to the repository).
[[ $lab == /* || ! -e $caller/$lab || $caller -ef . ]] || lab=$caller/$lab
[[ -z $img || $img == /* || $caller -ef . ]] || img=$caller/$img
[[ -f $lab ]] || { echo "no lab file $lab" >&2; exit 2; }

# 0. The lab file, checked whole before anything is built (mkroot.py --check prints the drone id).
command -v python3 >/dev/null || { echo "build.sh needs python3 (apt-get install python3)" >&2; exit 1; }
quiet=(--quiet); ((check_only)) && quiet=()
drone_id=$(python3 chroot-image/mkroot.py --check "${quiet[@]}" "${new_key[@]}" "$lab") || exit $?
[[ -n $img ]] || img=$out/adis-usb-$drone_id.img
if ((check_only)); then echo "build.sh: $lab is valid (drone $drone_id; image $img)"; exit 0; fi
case $target in
  *hf) gcc=arm-linux-gnueabihf-gcc; arch=armhf; triple=arm-linux-musleabihf; shim=target/arm-shim ;;
  *) gcc=arm-linux-gnueabi-gcc; arch=armel; triple=arm-linux-musleabi; shim=target/arm-shim-sf ;;
esac

# 1. Toolchain (idempotent).
SUDO=""; [[ $(id -u) -eq 0 ]] || SUDO=sudo
need=()
have() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
for p in rustc-web cargo-web rust-web-src gcc-arm-linux-gnueabihf gcc-arm-linux-gnueabi qemu-user file e2fsprogs fdisk python3; do
  have "$p" || need+=("$p")
done
# musl for each ARM ABI built: --also-soft-float builds the armel binary too, in this run.
archs=("$arch")
if ((also_sf)) && [[ $arch != armel ]]; then archs+=(armel); fi
for a in "${archs[@]}"; do
  have "musl-dev:$a" || need+=("musl-dev:$a")
done
if ((${#need[@]})); then
  echo "build.sh: installing ${need[*]}"
  for a in "${archs[@]}"; do
    dpkg --print-foreign-architectures | grep -qx "$a" || $SUDO dpkg --add-architecture "$a"
  done
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

# 2. The firmware. std's unwind wants libunwind.a; GCC's libgcc_eh.a has the same ARM EHABI
#    functions (and unwinds: the fw profile has panic = "unwind", so that the flight core
#    catches a controller's panic). Debian's rustc (not rustup's) matches rust-web-src.
mkdir -p "$shim"
cp "$($gcc -print-file-name=libgcc_eh.a)" "$shim/libunwind.a"
targets=(--target "$target")
if ((also_sf)) && [[ $target != armv7-unknown-linux-musleabi ]]; then
  mkdir -p target/arm-shim-sf
  cp "$(arm-linux-gnueabi-gcc -print-file-name=libgcc_eh.a)" target/arm-shim-sf/libunwind.a
  targets+=(--target armv7-unknown-linux-musleabi)
fi
start=$(date +%s.%N)
PATH=/usr/bin:$PATH RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1 CARGO_TARGET_DIR=target/arm \
  /usr/bin/cargo build --locked --profile fw "${targets[@]}" -Zbuild-std=std,panic_unwind \
  -p adis-controllers --bin adis-fw
end=$(date +%s.%N)
mkdir -p "$out"
${gcc%-gcc}-strip -o "$out/adis-fw" "target/arm/$target/fw/adis-fw"
# The unstripped binary (same code, with symbols) for gdb and the fault-injection test.
cp "target/arm/$target/fw/adis-fw" "$out/adis-fw.debug"
file "$out/adis-fw" | grep -q "ARM, EABI5.*statically linked" || { echo "not a static ARM EABI5 binary"; exit 1; }
printf 'build.sh: adis-fw %s bytes (%s), built in %.1f s\n' "$(stat -c %s "$out/adis-fw")" "$target" "$(echo "$end - $start" | bc 2>/dev/null || python3 -c "print($end-$start)")"

# 3. The chroot and the boot scripts, from the lab file, checked by the firmware just built.
root=$(mktemp -d)
fs=$(mktemp)
trap 'rm -rf "$root" "$fs"' EXIT
# WPA2: static wpa_supplicant and wpa_cli from Debian's source package, cached (wpa_supplicant.sh).
bash chroot-image/wpa_supplicant.sh "$gcc" "$out"
install -D -m 755 -t "$root/bin" "$out/wpa_supplicant" "$out/wpa_cli"
python3 chroot-image/mkroot.py "${new_key[@]}" "$lab" "$root"
cp "$out/adis-fw" "$root/bin/adis-fw"
chmod 755 "$root/bin/adis-fw"
if ! said=$(qemu-arm -r 2.6.32 "$out/adis-fw" --check-config "$root/etc/adis/adis-fw.toml" 2>&1); then
  printf '%s\n' "$said" >&2
  echo "build.sh: adis-fw --check-config refuses the configuration made from $lab (above): no image" >&2
  exit 2
fi
echo "build.sh: adis-fw --check-config (ARM, qemu-arm -r 2.6.32) accepts the configuration"

# 4. The image: the ext2 filesystem in a file of its own, then into partition 1 of a disk image.
#    mke2fs -d copies the staging tree with its modes (/tmp 1777). Device nodes without root:
#    debugfs writes them (std reads /dev/urandom when the kernel has no getrandom, as 2.6.32 has not).
fs_mib=32
mke2fs -q -F -t ext2 -L ADIS -d "$root" "$fs" "${fs_mib}M"
debugfs -w -f - "$fs" >/dev/null 2>&1 <<'DEBUGFS'
cd /dev
mknod null c 1 3
mknod zero c 1 5
mknod urandom c 1 9
sif null mode 020666
sif zero mode 020666
sif urandom mode 020666
DEBUGFS
mkdir -p "$(dirname "$img")"
rm -f "$img"
truncate -s $(((1 + fs_mib) * 1024 * 1024)) "$img"
# An MBR with one Linux partition from sector 2048 (1 MiB); the disk id is fixed ("ADIS").
sfdisk --quiet --no-reread --no-tell-kernel "$img" >/dev/null <<SFDISK
label: dos
label-id: 0x41444953
start=2048, size=$((fs_mib * 2048)), type=83
SFDISK
dd if="$fs" of="$img" bs=1M seek=1 conv=notrunc,sparse status=none
printf 'build.sh: %s (%s bytes: MBR, partition 1 ext2 "ADIS" %s MiB); write it to a stick (the whole device, not a partition) with: sudo dd if=%s of=/dev/sdX bs=4M conv=fsync\n' "$img" "$(stat -c %s "$img")" "$fs_mib" "$img"
