//! Resource slots: a job takes its cpus, memory and gpus from the pool before it starts.

use crate::pipeline::Resources;

/// A job needs more than this host has at all (it would wait forever).
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error("needs {want} gpu(s) but this host offers {have} (pass --gpus N)")]
    Gpus { want: u32, have: u32 },
    #[error("needs {want} MB of memory but this host offers {have} MB")]
    Memory { want: u64, have: u64 },
}

/// What this host offers to jobs.
#[derive(Debug, Clone, Copy)]
pub struct Pool {
    pub total: Resources,
    pub free: Resources,
}

impl Pool {
    pub fn new(total: Resources) -> Pool {
        Pool { total, free: total }
    }

    /// A request clamped to what the host has (a 4-cpu job on 2 slots takes both), or an
    /// error when it needs something the host lacks altogether.
    pub fn fit(&self, want: Resources) -> Result<Resources, FitError> {
        if want.gpus > self.total.gpus {
            return Err(FitError::Gpus { want: want.gpus, have: self.total.gpus });
        }
        if self.total.mem_mb > 0 && want.mem_mb > self.total.mem_mb {
            return Err(FitError::Memory { want: want.mem_mb, have: self.total.mem_mb });
        }
        Ok(Resources { cpus: want.cpus.min(self.total.cpus).max(1), mem_mb: want.mem_mb, gpus: want.gpus })
    }

    pub fn try_take(&mut self, r: Resources) -> bool {
        let mem_ok = self.total.mem_mb == 0 || r.mem_mb <= self.free.mem_mb;
        if r.cpus <= self.free.cpus && r.gpus <= self.free.gpus && mem_ok {
            self.free.cpus -= r.cpus;
            self.free.gpus -= r.gpus;
            if self.total.mem_mb > 0 {
                self.free.mem_mb -= r.mem_mb;
            }
            true
        } else {
            false
        }
    }

    pub fn give(&mut self, r: Resources) {
        self.free.cpus += r.cpus;
        self.free.gpus += r.gpus;
        if self.total.mem_mb > 0 {
            self.free.mem_mb += r.mem_mb;
        }
    }
}

/// Total memory of this host in MB (0 when unknown, which disables the memory check).
pub fn host_mem_mb() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("MemTotal:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map(|kb| kb / 1024)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_cpu_job_takes_two_slots() {
        let mut p = Pool::new(Resources { cpus: 3, mem_mb: 0, gpus: 0 });
        let two = p.fit(Resources { cpus: 2, mem_mb: 0, gpus: 0 }).unwrap();
        assert!(p.try_take(two));
        assert!(!p.try_take(two));
        assert!(p.try_take(Resources::default()));
        p.give(two);
        assert_eq!(p.free.cpus, 2);
        assert!(p.fit(Resources { cpus: 1, mem_mb: 0, gpus: 1 }).is_err());
        assert_eq!(p.fit(Resources { cpus: 8, mem_mb: 0, gpus: 0 }).unwrap().cpus, 3);
    }
}
