//! The two clocks of the harness, as `u64` nanoseconds.

/// Wall-clock time (CLOCK_REALTIME) in ns since the Unix epoch: the time base of log records,
/// the same clock SocketCAN's receive timestamps use.
pub fn wall_ns() -> u64 {
    clock_ns(libc::CLOCK_REALTIME)
}

/// Monotonic time (CLOCK_MONOTONIC) in ns: deadlines and intervals.
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; both clocks exist on every Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until the monotonic clock reads `deadline_ns` (clock_nanosleep with TIMER_ABSTIME), so
/// a periodic loop's error never accumulates.
pub fn sleep_until_monotonic(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Wait until the monotonic clock reads `deadline_ns`: sleep until `spin_ns` before it, then
/// spin on the clock. A sleeper wakes tens of microseconds late on a loaded or virtual machine
/// (timer slack, scheduler latency); a clock read is exact, at the price of a busy core for
/// the last `spin_ns` of each wait.
pub fn wait_until_monotonic(deadline_ns: u64, spin_ns: u64) {
    if deadline_ns > monotonic_ns() + spin_ns {
        sleep_until_monotonic(deadline_ns - spin_ns);
    }
    while monotonic_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}
