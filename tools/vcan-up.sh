#!/usr/bin/env bash
# Bring up a virtual SocketCAN interface for fpev-can (idempotent).
#
#   sudo tools/vcan-up.sh            # vcan0
#   sudo tools/vcan-up.sh vcan1      # any other name
#   tools/vcan-up.sh --check [IF]    # only report; changes nothing, needs no root
#   tools/vcan-up.sh can0            # real adapter: prints how to set it up, changes nothing
#
# Needs a kernel with SocketCAN and the vcan module (CONFIG_CAN_VCAN), iproute2, and
# root for modprobe/ip link. Exit status: 0 interface is up, 1 it could not be brought up
# (message says why), 2 bad usage.
#
# The VM tests (tests/vm) run this same script inside the guest as root: the guest is a
# Debian kernel booted by virtme-ng, which has vcan as a module. What that guest needs on
# the host: qemu-system-x86 (qemu-system-x86_64), linux-image-amd64 (/boot/vmlinuz-* with
# matching /lib/modules/*/.../vcan.ko*), busybox-static (virtme-ng builds its initramfs
# with busybox), can-utils (candump, cansend), iproute2 (ip), and `pip install virtme-ng`
# in the project venv (the `vm` extra). See tests/vm/harness.py.
set -euo pipefail

usage() { sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'; }

check_only=0
if [ "${1:-}" = "--check" ]; then check_only=1; shift; fi
case "${1:-}" in -h|--help) usage; exit 0 ;; -*) usage >&2; exit 2 ;; esac
[ $# -le 1 ] || { usage >&2; exit 2; }
ifname="${1:-vcan0}"
if ! [[ "$ifname" =~ ^[A-Za-z0-9_.-]{1,15}$ ]]; then
    echo "vcan-up: '$ifname' is not a valid interface name" >&2; exit 2
fi

say() { echo "vcan-up: $*"; }
die() { echo "vcan-up: $*" >&2; exit 1; }

command -v ip >/dev/null || die "'ip' not found: install iproute2"

is_up() { ip link show dev "$1" 2>/dev/null | head -n1 | grep -Eq '<([^>]*,)?UP[,>]'; }
link_type() { ip -d link show dev "$1" 2>/dev/null | awk 'NR==2 {print $1}'; }  # link/can

case "$ifname" in
vcan*) ;;
*)
    # A real adapter (can0, slcan0, ...): the bitrate is a property of the bus, so this
    # script does not guess it. fpev4 runs classic CAN at 1 Mbit/s.
    if ip link show dev "$ifname" >/dev/null 2>&1; then
        state=down; is_up "$ifname" && state=up
        say "$ifname exists ($(link_type "$ifname"), $state); nothing changed."
    else
        say "$ifname does not exist: is the adapter plugged in and its driver loaded?"
    fi
    cat <<EOF
vcan-up: to configure a real CAN adapter for fpev4 (classic CAN, 1 Mbit/s), as root:
    ip link set $ifname down
    ip link set $ifname type can bitrate 1000000 restart-ms 100
    ip link set $ifname up
vcan-up: then run fpev-can run -i socketcan -c $ifname.
EOF
    exit 0
    ;;
esac

if [ "$check_only" = 1 ]; then
    if is_up "$ifname"; then say "$ifname is up"; exit 0; fi
    if ip link show dev "$ifname" >/dev/null 2>&1; then say "$ifname exists but is down"; exit 1; fi
    if [ -d /sys/module/vcan ]; then
        say "$ifname does not exist (vcan module loaded); run: sudo $0 $ifname"
    else
        say "$ifname does not exist and vcan is not loaded; run: sudo $0 $ifname"
    fi
    exit 1
fi

if is_up "$ifname" && [ "$(link_type "$ifname")" = "link/can" ]; then
    say "$ifname is already up; nothing to do."
    exit 0
fi

[ "$(id -u)" = 0 ] || die "needs root to load vcan and create $ifname: sudo $0 $ifname"

if [ ! -d /sys/module/vcan ]; then
    if ! err="$(modprobe vcan 2>&1)"; then
        die "cannot load the vcan module (${err:-modprobe failed}).
vcan-up: this kernel ($(uname -r)) may lack SocketCAN/vcan (CONFIG_CAN_VCAN); on such
vcan-up: machines use the VM tests instead: make test-vm (see tests/vm)."
    fi
    say "loaded the vcan module"
fi

if ip link show dev "$ifname" >/dev/null 2>&1; then
    t="$(link_type "$ifname")"
    [ "$t" = "link/can" ] || die "$ifname exists but is not a CAN interface ($t)"
else
    ip link add dev "$ifname" type vcan || die "'ip link add dev $ifname type vcan' failed"
    say "created $ifname"
fi
ip link set up "$ifname" || die "'ip link set up $ifname' failed"
is_up "$ifname" || die "$ifname did not come up"
say "$ifname is up (try: candump -L $ifname, and cansend $ifname 123#DEADBEEF elsewhere)"
