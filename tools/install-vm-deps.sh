#!/usr/bin/env bash
# Install what tools/socketcan-vm needs, idempotently:
#   - Debian packages: qemu-system-x86 busybox-static can-utils kmod cpio, and gerbv (the
#     reference Gerber renderer some tests compare with)
#   - a Debian kernel (the versioned package that linux-image-amd64 depends on),
#     unpacked into the cache with only the modules the VM needs (+ their deps).
#
# Cache: $PCBGANTRY_VM_CACHE, default ${XDG_CACHE_HOME:-~/.cache}/pcbgantry-vm
#   kernel/vmlinuz, kernel/lib/modules/<ver>/..., kernel/VERSION
# Re-running is cheap (a few dpkg queries). Needs root (or sudo) for apt-get.
set -euo pipefail

CACHE="${PCBGANTRY_VM_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/pcbgantry-vm}"
PKGS=(qemu-system-x86 busybox-static can-utils kmod cpio gerbv)
# Modules wanted in the guest (dependencies are resolved from modules.dep).
WANT_MODULES=(virtio_pci virtio_net 9pnet_virtio 9p can can-raw can-bcm can-gw vcan vxcan overlay)

log() { printf 'install-vm-deps: %s\n' "$*" >&2; }

SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi

apt_updated=0
apt_update() {
    if [ "$apt_updated" = 0 ]; then
        log "apt-get update"
        $SUDO apt-get update -qq
        apt_updated=1
    fi
}

mkdir -p "$CACHE"
exec 9>"$CACHE/.lock"
flock 9   # one installer at a time per cache

# ---- 1. Debian packages ------------------------------------------------------
missing=()
for p in "${PKGS[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
        missing+=("$p")
    fi
done
if [ "${#missing[@]}" -gt 0 ]; then
    apt_update
    log "apt-get install ${missing[*]}"
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
    log "packages present: ${PKGS[*]}"
fi

# ---- 2. kernel + modules -----------------------------------------------------
KDIR="$CACHE/kernel"

# The uncompressed ELF vmlinux boots through qemu's PVH entry: that skips the
# bzImage's xz decompression, which takes ~6 s under TCG.
extract_vmlinux() {  # $1 = bzImage, $2 = output ELF
    local img="$1" outf="$2" tmp="$2.tmp" magic off cmd
    for magic in '\xfd\x37\x7a\x58\x5a\x00:xz -dc' '\x28\xb5\x2f\xfd:zstd -dcq' '\x1f\x8b\x08:gzip -dc'; do
        cmd="${magic#*:}"
        for off in $(LC_ALL=C grep -obUaP "${magic%%:*}" "$img" 2>/dev/null | cut -d: -f1 | head -n 5); do
            tail -c "+$((off + 1))" "$img" | $cmd > "$tmp" 2>/dev/null || true
            if [ "$(head -c 4 "$tmp" 2>/dev/null | od -An -c | tr -d ' ')" = '177ELF' ]; then
                mv "$tmp" "$outf"
                return 0
            fi
        done
    done
    rm -f "$tmp"
    return 1
}

if [ -f "$KDIR/VERSION" ] && [ -f "$KDIR/vmlinuz" ] && [ -d "$KDIR/lib/modules/$(cat "$KDIR/VERSION")" ]; then
    if [ ! -f "$KDIR/vmlinux" ]; then
        extract_vmlinux "$KDIR/vmlinuz" "$KDIR/vmlinux" && log "extracted $KDIR/vmlinux" ||
            log "could not extract vmlinux (the harness boots the slower bzImage)"
    fi
    log "kernel cached: $KDIR ($(cat "$KDIR/VERSION"))"
    exit 0
fi

mkdir -p "$CACHE"
work="$(mktemp -d "$CACHE/.kernel-work.XXXXXX")"
trap 'rm -rf "$work"' EXIT

# The metapackage linux-image-amd64 depends on the real, versioned package.
kpkg="$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/^ *Depends: \(linux-image-[0-9][^ ]*-amd64\)$/\1/p' | head -n1)"
if [ -z "$kpkg" ]; then
    apt_update
    kpkg="$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/^ *Depends: \(linux-image-[0-9][^ ]*-amd64\)$/\1/p' | head -n1)"
fi
[ -n "$kpkg" ] || { log "cannot resolve the linux-image-*-amd64 package behind linux-image-amd64"; exit 1; }
log "downloading $kpkg"
(cd "$work" && apt-get download -qq "$kpkg" 2>/dev/null) || { apt_update; (cd "$work" && apt-get download -qq "$kpkg"); }
deb="$(ls "$work"/linux-image-*.deb | head -n1)"
log "unpacking $(basename "$deb")"
dpkg -x "$deb" "$work/root"

kver="$(ls "$work/root/lib/modules" | head -n1)"
src="$work/root/lib/modules/$kver"
[ -f "$work/root/boot/vmlinuz-$kver" ] || { log "no vmlinuz in $deb"; exit 1; }
depmod -b "$work/root" "$kver"

# Keep only the wanted modules and their dependencies (the full tree is ~400 MB).
stage="$work/stage"
mkdir -p "$stage/lib/modules/$kver"
for f in modules.builtin modules.builtin.modinfo modules.order; do
    [ -f "$src/$f" ] && cp "$src/$f" "$stage/lib/modules/$kver/"
done
for m in "${WANT_MODULES[@]}"; do
    modprobe -d "$work/root" -S "$kver" --show-depends "$m" 2>/dev/null | awk '$1=="insmod"{print $2}' || true
done | sort -u | while read -r ko; do
    rel="${ko#"$work/root"/}"
    mkdir -p "$stage/$(dirname "$rel")"
    cp "$ko" "$stage/$rel"
done
# busybox modprobe/insmod may not read compressed modules: store them plain.
find "$stage/lib/modules" -name '*.ko.xz' -exec xz -d {} + 2>/dev/null || true
find "$stage/lib/modules" -name '*.ko.zst' -exec zstd -q -d --rm {} + 2>/dev/null || true
find "$stage/lib/modules" -name '*.ko.gz' -exec gzip -d {} + 2>/dev/null || true
depmod -b "$stage" "$kver"
for m in "${WANT_MODULES[@]}"; do
    modprobe -d "$stage" -S "$kver" --show-depends "$m" >/dev/null 2>&1 ||
        { log "module $m missing from $kpkg"; exit 1; }
done
cp "$work/root/boot/vmlinuz-$kver" "$stage/vmlinuz"
extract_vmlinux "$stage/vmlinuz" "$stage/vmlinux" ||
    log "could not extract vmlinux (the harness boots the slower bzImage)"
echo "$kver" > "$stage/VERSION"
echo "$kpkg" > "$stage/PACKAGE"

rm -rf "$KDIR.old"
[ -e "$KDIR" ] && mv "$KDIR" "$KDIR.old"
mv "$stage" "$KDIR"
rm -rf "$KDIR.old"
log "kernel $kver ready in $KDIR ($(du -sh "$KDIR" | cut -f1))"
