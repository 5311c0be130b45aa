#!/bin/busybox sh
# /init of the tools/socketcan-vm initramfs (busybox-static + a few kernel modules).
#
# 1. load virtio/9p/CAN modules, 2. mount the host root (9p, read-only) under a
# tmpfs-backed overlay so the chroot is writable (writes stay in guest RAM) while
# the host's /tmp, venvs and checkout stay visible, 3. mount the writable results
# share at its host path, 4. create + up the vcan interfaces, 5. chroot and run
# the command script the harness left in the results share, 6. store its exit
# code and power off.  Any failure before the command runs exits with rc 200+.
export PATH=/bin:/sbin
B=/bin/busybox

log() { echo "socketcan-vm-guest: $*"; }
die() {
    rc=$1; shift
    log "FATAL: $*"
    [ -d /out/.vm ] && echo "$rc" > /out/.vm/rc
    sync
    $B poweroff -f
    sleep 5
}

$B mkdir -p /proc /sys /dev /lower /upper /newroot /out /tmp
$B mount -t proc proc /proc
$B mount -t sysfs sysfs /sys
$B mount -t devtmpfs devtmpfs /dev 2>/dev/null
exec </dev/null >/dev/console 2>&1
$B stty -onlcr 2>/dev/null

for m in virtio_pci 9pnet_virtio 9p can can-raw can-bcm vcan overlay; do
    $B modprobe "$m" || die 201 "modprobe $m failed"
done
# optional extras (gateway, virtual CAN tunnel); absence is not fatal
$B modprobe can-gw 2>/dev/null
$B modprobe vxcan 2>/dev/null

MSIZE=${VM_MSIZE:-262144}
$B mount -t 9p -o trans=virtio,version=9p2000.L,msize=$MSIZE out /out ||
    die 202 "mount of the results share failed"
[ -f /out/.vm/config ] || die 203 "no /out/.vm/config in the results share"
. /out/.vm/config    # VM_OUT VM_IFACES VM_ROOT_CACHE VM_ROOT_MODE VM_RUN VM_MSIZE VM_TMP_OVERLAY_SAFE
MSIZE=${VM_MSIZE:-$MSIZE}

$B mount -t 9p -o trans=virtio,version=9p2000.L,msize=$MSIZE,ro,cache=$VM_ROOT_CACHE hostroot /lower ||
    die 204 "mount of the host root failed"

R=/newroot
$B mount -t tmpfs -o mode=0755 tmpfs /upper
$B mkdir -p /upper/u /upper/w
if [ "$VM_ROOT_MODE" != ro ] && $B mount -t overlay overlay -o lowerdir=/lower,upperdir=/upper/u,workdir=/upper/w $R 2>/dev/null; then
    log "root: host / (9p, read-only) + tmpfs overlay (writes stay in the VM)"
else
    # No overlay: plain read-only root. Give a writable /tmp only when nothing the
    # command needs lives under the host's /tmp (a tmpfs would hide it).
    $B mount --bind /lower $R || die 205 "bind mount of the host root failed"
    if [ "$VM_TMP_OVERLAY_SAFE" = 1 ]; then
        $B mount -t tmpfs -o mode=1777 tmpfs $R/tmp
        log "root: host / read-only, tmpfs /tmp (no overlayfs)"
    else
        log "root: host / read-only, /tmp read-only (no overlayfs; checkout, python or results under /tmp)"
    fi
fi

$B mount -t proc proc $R/proc || die 206 "mount proc in the chroot failed"
$B mount -t sysfs sysfs $R/sys
$B mount -t devtmpfs devtmpfs $R/dev || die 207 "mount devtmpfs in the chroot failed"
$B mkdir -p $R/dev/pts $R/dev/shm
$B mount -t devpts -o newinstance,ptmxmode=0666 devpts $R/dev/pts
$B mount -t tmpfs -o mode=1777 tmpfs $R/dev/shm
[ -d $R/run ] && $B mount -t tmpfs -o mode=0755 tmpfs $R/run
$B mkdir -p "$R$VM_OUT" 2>/dev/null
$B mount --bind /out "$R$VM_OUT" || die 208 "bind mount of the results share at $VM_OUT failed"

$B ip link set lo up
for i in $VM_IFACES; do
    $B ip link add dev "$i" type vcan || die 209 "ip link add dev $i type vcan failed"
    $B ip link set up "$i" || die 209 "ip link set up $i failed"
done

read up _ </proc/uptime
log "ready after ${up}s guest uptime; interfaces: $VM_IFACES"
echo "$up" > /out/.vm/ready-uptime
echo "=== socketcan-vm: command start ==="

$B env -i $B chroot $R /bin/sh "$VM_RUN"
rc=$?

# Let background processes the command left (candump ...) flush and exit.
$B kill -TERM -1 2>/dev/null
n=0
while [ $n -lt 20 ]; do
    left=0
    for d in /proc/[0-9]*; do
        [ "${d#/proc/}" = 1 ] && continue
        $B readlink "$d/exe" >/dev/null 2>&1 && left=1 && break
    done
    [ $left = 0 ] && break
    $B usleep 100000
    n=$((n + 1))
done
[ $left = 1 ] && $B kill -KILL -1 2>/dev/null

echo "=== socketcan-vm: command exit $rc ==="
echo "$rc" > /out/.vm/rc
$B sync
$B poweroff -f
sleep 5
