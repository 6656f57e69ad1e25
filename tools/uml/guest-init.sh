#!/bin/sh
# PID 1 of the throwaway User-Mode Linux guest started by vcan-setup.sh --uml.
# The host's root file system is the guest's (hostfs); the job directory named by the kernel
# argument pantograph_job= holds the command, its working directory and environment; the exit
# status goes back in $pantograph_job/status.
PATH=/usr/sbin:/usr/bin:/sbin:/bin
BB=/usr/bin/busybox
job="$pantograph_job"
$BB mount -t proc proc /proc
$BB mount -t sysfs sysfs /sys
$BB mkdir -p /dev/pts /dev/shm
$BB mount -t devpts devpts /dev/pts 2>/dev/null
$BB mount -t tmpfs tmpfs /dev/shm
$BB mount -t tmpfs tmpfs /run
mods=/usr/lib/uml/modules/$($BB uname -r)/kernel
for m in net/can/can net/can/can-raw net/can/can-bcm net/can/can-gw drivers/net/can/dev/can-dev drivers/net/can/vcan net/sched/sch_tbf; do
    [ -f "$mods/$m.ko" ] && $BB insmod "$mods/$m.ko" 2>/dev/null
done
ip link set lo up
for i in $(cat "$job/ifaces" 2>/dev/null || echo vcan0); do
    ip link add dev "$i" type vcan && ip link set "$i" up
done
: > "$job/started"
/bin/bash "$job/cmd" < /dev/null
echo $? > "$job/status"
$BB sync
$BB poweroff -f
