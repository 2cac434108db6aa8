#!/bin/sh
# Create and bring up a SocketCAN virtual CAN interface (idempotent).
# Usage: vcan-up [--fd] [IFACE]      (default IFACE: vcan0)
#   --fd   set MTU 72 (CAN FD); otherwise MTU 16 (classic CAN)
# Needs root and a kernel with vcan; where the kernel lacks CAN (this
# project's dev machines and CI), run the tests through uml-run.
set -eu

usage() { echo "usage: vcan-up [--fd] [IFACE]" >&2; exit 2; }
fd=0
iface=vcan0
for arg in "$@"; do
    case "$arg" in
        --fd) fd=1 ;;
        -h|--help) usage ;;
        -*) echo "vcan-up: unknown option '$arg' (expected --fd or an interface name)" >&2; exit 2 ;;
        *) iface=$arg ;;
    esac
done
case "$iface" in
    ''|*[!A-Za-z0-9_.-]*) echo "vcan-up: bad interface name '$iface' (expected [A-Za-z0-9_.-]{1,15})" >&2; exit 2 ;;
esac
if [ ${#iface} -gt 15 ]; then
    echo "vcan-up: interface name '$iface' is longer than 15 characters" >&2; exit 2
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "vcan-up: must run as root to create $iface (try: sudo vcan-up $*)" >&2; exit 1
fi
PATH=$PATH:/usr/sbin:/sbin
if ! command -v ip >/dev/null 2>&1; then
    echo "vcan-up: 'ip' not found: install iproute2 (.ci/install-uml)" >&2; exit 1
fi
mtu=16
[ "$fd" -eq 1 ] && mtu=72

if ip link show dev "$iface" >/dev/null 2>&1; then
    kind=$(ip -d link show dev "$iface" | sed -n 's/^ *\(vcan\) .*/\1/p' | head -n 1)
    if [ "$kind" != vcan ]; then
        echo "vcan-up: $iface exists but is not a vcan interface" >&2; exit 1
    fi
else
    if ! err=$(ip link add dev "$iface" type vcan 2>&1); then
        modprobe vcan >/dev/null 2>&1 || true
        if ! err=$(ip link add dev "$iface" type vcan 2>&1); then
            echo "vcan-up: this kernel lacks vcan support ($err): run through uml-run instead" >&2
            exit 1
        fi
    fi
fi
ip link set dev "$iface" down
ip link set dev "$iface" mtu "$mtu"
ip link set dev "$iface" up
echo "vcan-up: $iface is up (mtu $mtu$( [ "$fd" -eq 1 ] && echo ', CAN FD' ))"
