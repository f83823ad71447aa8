#!/usr/bin/env bash
# A static ARM wpa_supplicant (and wpa_cli, wpa_passphrase) for the stick, built from Debian's own
# source package `wpa` (Debian's patches applied by dpkg-source), for WPA2-PSK / WPA-PSK lab
# networks: the drone's stock firmware has none.
#   usage: chroot-image/wpa_supplicant.sh GCC OUT_DIR      (called by chroot-image/build.sh)
#   GCC: arm-linux-gnueabihf-gcc (hard-float) or arm-linux-gnueabi-gcc (soft-float, --soft-float)
# Leaves OUT_DIR/wpa_supplicant and OUT_DIR/wpa_cli (static, stripped, go into the chroot's /bin),
# OUT_DIR/wpa_passphrase (for the tests only) and OUT_DIR/wpa_supplicant.version.
# Cached in target/wpa/VERSION/ARCH-HASH (HASH: of this script, so a changed .config rebuilds):
# a second run only copies. Cold: adds a deb-src entry for the running Debian release if apt has
# none, apt-get update, apt-get source, make -j2.
set -euo pipefail
cd "$(dirname "$0")/.."
gcc=$1; out=$2
cross=${gcc%-gcc}                                  # arm-linux-gnueabihf / arm-linux-gnueabi
case $cross in
  *hf) musl=arm-linux-musleabihf ;;
  *) musl=arm-linux-musleabi ;;
esac
SUDO=""; [[ $(id -u) -eq 0 ]] || SUDO=sudo
have() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
need=()
for p in dpkg-dev make xz-utils; do have "$p" || need+=("$p"); done
if ((${#need[@]})); then
  echo "wpa_supplicant.sh: installing ${need[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

# The newest `wpa` source version apt knows (from the local indexes: no network when warm).
newest() {
  local v best=""
  for v in $(apt-cache showsrc --only-source wpa 2>/dev/null | sed -n 's/^Version: //p'); do
    if [[ -z $best ]] || dpkg --compare-versions "$v" gt "$best"; then best=$v; fi
  done
  echo "$best"
}
ver=$(newest)
if [[ -z $ver ]]; then
  . /etc/os-release
  src=/etc/apt/sources.list.d/adis-deb-src.sources
  echo "wpa_supplicant.sh: apt knows no source of wpa (no deb-src for $VERSION_CODENAME?): adding $src"
  $SUDO tee "$src" >/dev/null <<EOF
# Added by ADIS chroot-image/wpa_supplicant.sh: Debian's source packages (apt-get source wpa).
Types: deb-src
URIs: http://deb.debian.org/debian
Suites: $VERSION_CODENAME $VERSION_CODENAME-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg

Types: deb-src
URIs: http://deb.debian.org/debian-security
Suites: $VERSION_CODENAME-security
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
  $SUDO apt-get update -qq || echo "wpa_supplicant.sh: apt-get update failed"
  ver=$(newest)
fi
hash=$(sha256sum "$0" | cut -c1-12)
if [[ -z $ver ]]; then
  # Offline, no source index: the newest build already cached, if any.
  last=$(ls -d target/wpa/*/"$musl-$hash" 2>/dev/null | sort -V | tail -1 || true)
  [[ -n $last ]] || { echo "wpa_supplicant.sh: apt knows no source package wpa"; exit 1; }
  ver=$(cat "$last/version")
  echo "wpa_supplicant.sh: apt knows no source package wpa: using the cached build of $ver"
fi
uver=${ver#*:}                                     # no epoch: make does not like ':' in paths
cache=target/wpa/$uver/$musl-$hash
if [[ ! -x $cache/wpa_supplicant ]]; then
  start=$(date +%s)
  dl=target/wpa/$uver/src
  if ! ls "$dl"/wpa_*.dsc >/dev/null 2>&1; then
    rm -rf "$dl.tmp"; mkdir -p "$dl.tmp"
    # (apt verifies the files against its signed index; the _apt sandbox note is noise here)
    (cd "$dl.tmp" && apt-get source -qq --download-only "wpa=$ver" >/dev/null 2> >(grep -v unsandboxed >&2))
    rm -rf "$dl"; mv "$dl.tmp" "$dl"
  fi
  work=$cache.tmp
  rm -rf "$work"; mkdir -p "$work"
  # (Debian's patches applied; gpgv has no Debian keyring here: the checksums were checked by apt)
  dpkg-source -q -x "$(ls "$dl"/wpa_*.dsc)" "$work/wpa" >/dev/null 2> >(grep -v '^gpgv:' >&2)
  # Linux's headers (linux/wireless.h, ...) of the cross toolchain, after musl's own.
  mkdir -p "$work/kinc"
  for d in linux asm asm-generic; do ln -s "/usr/$cross/include/$d" "$work/kinc/$d"; done
  # WPA2-PSK (CCMP) and WPA-PSK (TKIP) through wireless extensions: no nl80211 (no libnl), no
  # EAP, no WPS, no dbus, internal crypto (no OpenSSL). NO_RANDOM_POOL: keys come from
  # /dev/urandom only (no getrandom, which 2.6.32 lacks; no /dev/random, which the chroot lacks).
  cat >"$work/wpa/wpa_supplicant/.config" <<'EOF'
CONFIG_DRIVER_WEXT=y
CONFIG_TLS=internal
CONFIG_INTERNAL_LIBTOMMATH=y
CONFIG_CRYPTO=internal
CONFIG_CTRL_IFACE=y
CONFIG_BACKEND=file
CONFIG_NO_CONFIG_WRITE=y
CONFIG_NO_RANDOM_POOL=y
CONFIG_DEBUG_FILE=y
CONFIG_L2_PACKET=linux
CONFIG_OS=unix
CONFIG_ELOOP=eloop
CONFIG_MAIN=main
EOF
  (cd "$work/wpa/wpa_supplicant" &&
    CC="$gcc -specs=/usr/lib/$musl/musl-gcc.specs" CFLAGS="-Os -MMD -Wall -idirafter $PWD/../../kinc" \
      LDFLAGS="-static" make -s -j2 wpa_supplicant wpa_cli wpa_passphrase >build.log 2>&1) || {
    tail -30 "$work/wpa/wpa_supplicant/build.log"; echo "wpa_supplicant.sh: build failed"; exit 1; }
  for b in wpa_supplicant wpa_cli wpa_passphrase; do
    "$cross-strip" -o "$work/$b" "$work/wpa/wpa_supplicant/$b"
  done
  echo "$ver" >"$work/version"
  rm -rf "$work/wpa" "$work/kinc" "$cache"; mv "$work" "$cache"
  echo "wpa_supplicant.sh: built wpa $ver for $musl in $(($(date +%s) - start)) s"
fi
mkdir -p "$out"
for b in wpa_supplicant wpa_cli wpa_passphrase; do cp "$cache/$b" "$out/$b"; done
cp "$cache/version" "$out/wpa_supplicant.version"
file "$out/wpa_supplicant" | grep -q "ARM, EABI5.*statically linked" || { echo "wpa_supplicant: not a static ARM EABI5 binary"; exit 1; }
printf 'build.sh: wpa_supplicant %s bytes, wpa_cli %s bytes (Debian wpa %s, %s)\n' \
  "$(stat -c %s "$out/wpa_supplicant")" "$(stat -c %s "$out/wpa_cli")" "$ver" "$musl"
