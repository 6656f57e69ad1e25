//! Pinning a thread to one CPU (sched_setaffinity): the controller's real-time thread and the
//! emulator's loop, on an isolated core when the machine has one.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum CpuError {
    #[error("--cpu {cpu}: not a CPU this process may run on (allowed: {allowed})")]
    NotAllowed { cpu: usize, allowed: String },
    #[error("cannot pin to CPU {cpu}")]
    Pin {
        cpu: usize,
        #[source]
        source: std::io::Error,
    },
}

/// The CPUs the calling thread may run on.
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity writes at most its size.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return vec![];
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

/// A CPU list as the kernel writes one (`0-3,6`).
pub fn cpu_list(cpus: &[usize]) -> String {
    let mut parts: Vec<String> = vec![];
    let mut i = 0;
    while i < cpus.len() {
        let mut j = i;
        while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            cpus[i].to_string()
        } else {
            format!("{}-{}", cpus[i], cpus[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

/// Check that `cpu` is one this process may run on (bad input, before anything starts).
pub fn check_cpu(cpu: usize) -> Result<(), CpuError> {
    let allowed = allowed_cpus();
    if allowed.contains(&cpu) {
        Ok(())
    } else {
        Err(CpuError::NotAllowed {
            cpu,
            allowed: cpu_list(&allowed),
        })
    }
}

/// Pin the calling thread to `cpu`; threads it starts afterwards inherit the pinning.
pub fn pin_current_thread(cpu: usize) -> Result<(), CpuError> {
    check_cpu(cpu)?;
    // SAFETY: a zeroed cpu_set_t is a valid empty set; cpu < CPU_SETSIZE as it was allowed.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(CpuError::Pin {
                cpu,
                source: std::io::Error::last_os_error(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_join_runs() {
        assert_eq!(cpu_list(&[0, 1, 2, 3, 6]), "0-3,6");
        assert_eq!(cpu_list(&[1]), "1");
        assert_eq!(cpu_list(&[0, 2, 3]), "0,2-3");
        assert_eq!(cpu_list(&[]), "");
    }

    #[test]
    fn a_cpu_beyond_the_allowed_ones_is_refused_by_number() {
        let allowed = allowed_cpus();
        assert!(!allowed.is_empty());
        let beyond = allowed.last().unwrap() + 1;
        let e = check_cpu(beyond).unwrap_err().to_string();
        assert!(e.contains(&format!("--cpu {beyond}")), "{e}");
        assert!(check_cpu(allowed[0]).is_ok());
    }
}
