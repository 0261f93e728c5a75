//! Real-time process set-up: `SCHED_FIFO`, `mlockall`, CPU affinity.
//!
//! Each is optional, and each can fail for ordinary reasons (no `CAP_SYS_NICE`, an
//! `RLIMIT_MEMLOCK` too small, a CPU that does not exist, a container that forbids it). A control
//! daemon must still run, but the operator must know what it got: a run whose ticker was not
//! `SCHED_FIFO` has different latency. So nothing is silently ignored: [`apply_realtime`] tries
//! each request and returns a [`RealtimeReport`] that says, per item, applied or not and why
//! (the errno text). Log it at start-up (`Display` gives one line) and store it with the run
//! (it is serde-serializable).
//!
//! `sched_setscheduler` and `sched_setaffinity` are called for the *calling thread* (pid 0);
//! call [`apply_realtime`] from the thread that ticks, before starting it. Threads it spawns
//! afterwards inherit both; threads that already exist (a tokio runtime's workers) keep theirs.
//!
//! `mlockall` covers the whole process, and with `MCL_FUTURE` every later allocation too,
//! thread stacks included. Without `CAP_IPC_LOCK` the total is capped by `RLIMIT_MEMLOCK`
//! (often 8 MiB), and once it is reached later `mmap`s fail: an allocation failure aborts the
//! daemon. So ask for it only where the process runs privileged or the limit is raised
//! (`ulimit -l`).

use std::fmt;
use std::io;

use serde::{Deserialize, Serialize};

/// What to ask of the kernel. The default asks for nothing.
#[derive(Clone, PartialEq, Eq, Debug, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RealtimeRequest {
    /// `SCHED_FIFO` at this priority (1..=99 on Linux) for the calling thread.
    #[serde(default)]
    pub fifo_priority: Option<u8>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page faults to disk in the loop.
    #[serde(default)]
    pub lock_memory: bool,
    /// Pin the calling thread to these CPUs.
    #[serde(default)]
    pub cpu_affinity: Option<Vec<usize>>,
}

/// The outcome of one request.
#[derive(Clone, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "status", content = "reason")]
pub enum Outcome {
    /// Not asked for.
    NotRequested,
    /// Asked for and applied.
    Applied,
    /// Asked for and refused; the reason (errno text or a validation message).
    Failed(String),
}

impl Outcome {
    /// Whether it was applied.
    pub fn is_applied(&self) -> bool {
        matches!(self, Outcome::Applied)
    }

    fn from_result(r: Result<(), String>) -> Self {
        match r {
            Ok(()) => Outcome::Applied,
            Err(reason) => Outcome::Failed(reason),
        }
    }
}

/// What [`apply_realtime`] achieved, item by item.
#[derive(Clone, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct RealtimeReport {
    /// The request, for the record.
    pub request: RealtimeRequest,
    /// `SCHED_FIFO`.
    pub fifo: Outcome,
    /// `mlockall`.
    pub lock_memory: Outcome,
    /// CPU affinity.
    pub cpu_affinity: Outcome,
}

impl RealtimeReport {
    /// Whether everything requested was applied.
    pub fn all_applied(&self) -> bool {
        [&self.fifo, &self.lock_memory, &self.cpu_affinity]
            .iter()
            .all(|o| !matches!(o, Outcome::Failed(_)))
    }
}

impl fmt::Display for RealtimeReport {
    /// One line, e.g. `sched_fifo=80: applied; mlockall: failed (Cannot allocate memory);
    /// affinity=[1]: not requested`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fn outcome(o: &Outcome) -> String {
            match o {
                Outcome::NotRequested => "not requested".into(),
                Outcome::Applied => "applied".into(),
                Outcome::Failed(reason) => format!("FAILED ({reason})"),
            }
        }
        let fifo = match self.request.fifo_priority {
            Some(p) => format!("sched_fifo={p}"),
            None => "sched_fifo".into(),
        };
        let cpus = match &self.request.cpu_affinity {
            Some(cpus) => format!("affinity={cpus:?}"),
            None => "affinity".into(),
        };
        write!(
            f,
            "{fifo}: {}; mlockall: {}; {cpus}: {}",
            outcome(&self.fifo),
            outcome(&self.lock_memory),
            outcome(&self.cpu_affinity)
        )
    }
}

/// Applies what `request` asks for, each item independently, and reports the outcome of each.
/// Never fails as a whole; see the module docs.
pub fn apply_realtime(request: &RealtimeRequest) -> RealtimeReport {
    let fifo = match request.fifo_priority {
        None => Outcome::NotRequested,
        Some(priority) => Outcome::from_result(set_fifo_priority(priority)),
    };
    let lock_memory = if request.lock_memory {
        Outcome::from_result(lock_all_memory())
    } else {
        Outcome::NotRequested
    };
    let cpu_affinity = match &request.cpu_affinity {
        None => Outcome::NotRequested,
        Some(cpus) => Outcome::from_result(set_cpu_affinity(cpus)),
    };
    let report = RealtimeReport {
        request: request.clone(),
        fifo,
        lock_memory,
        cpu_affinity,
    };
    if !report.all_applied() {
        tracing::warn!(%report, "Real-time request not fully applied");
    }
    report
}

fn errno_text() -> String {
    io::Error::last_os_error().to_string()
}

/// `sched_setscheduler(0, SCHED_FIFO, priority)` for the calling thread.
fn set_fifo_priority(priority: u8) -> Result<(), String> {
    // SAFETY: plain queries with no pointers.
    let (min, max) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    let priority = libc::c_int::from(priority);
    if priority < min || priority > max {
        return Err(format!("priority {priority} outside {min}..={max}"));
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param that outlives the call; pid 0 is this thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 { Ok(()) } else { Err(errno_text()) }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
fn lock_all_memory() -> Result<(), String> {
    // SAFETY: no pointers; only changes paging of this process.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 { Ok(()) } else { Err(errno_text()) }
}

/// `sched_setaffinity(0, cpus)` for the calling thread.
fn set_cpu_affinity(cpus: &[usize]) -> Result<(), String> {
    if cpus.is_empty() {
        return Err("empty CPU list".into());
    }
    // SAFETY: `cpu_set_t` is a plain bit array; all-zero is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let capacity = 8 * std::mem::size_of::<libc::cpu_set_t>();
    for &cpu in cpus {
        if cpu >= capacity {
            return Err(format!("CPU {cpu} beyond the {capacity} a cpu_set_t holds"));
        }
        // SAFETY: `cpu` is below the set's capacity (checked above), so the bit is in bounds.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: `set` is a valid cpu_set_t of the size passed; pid 0 is this thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 { Ok(()) } else { Err(errno_text()) }
}

/// CPUs the calling thread may run on (`sched_getaffinity`), for reports and checks.
pub fn current_cpu_affinity() -> io::Result<Vec<usize>> {
    // SAFETY: `cpu_set_t` is a plain bit array; all-zero is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `set` is a valid, writable cpu_set_t of the size passed.
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    let capacity = 8 * std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: every index is below the set's capacity.
    Ok((0..capacity)
        .filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_requested_reports_nothing_requested() {
        let report = apply_realtime(&RealtimeRequest::default());
        assert_eq!(report.fifo, Outcome::NotRequested);
        assert_eq!(report.lock_memory, Outcome::NotRequested);
        assert_eq!(report.cpu_affinity, Outcome::NotRequested);
        assert!(report.all_applied());
        assert_eq!(
            report.to_string(),
            "sched_fifo: not requested; mlockall: not requested; affinity: not requested"
        );
    }

    #[test]
    fn invalid_requests_fail_with_a_reason_instead_of_being_ignored() {
        let report = apply_realtime(&RealtimeRequest {
            fifo_priority: Some(0), // below SCHED_FIFO's minimum of 1
            lock_memory: false,
            cpu_affinity: Some(vec![]),
        });
        assert!(matches!(&report.fifo, Outcome::Failed(r) if r.contains("outside")));
        assert!(matches!(&report.cpu_affinity, Outcome::Failed(r) if r.contains("empty")));
        assert!(!report.all_applied());
        assert!(report.to_string().contains("FAILED"));
        let report = apply_realtime(&RealtimeRequest {
            cpu_affinity: Some(vec![1_000_000]),
            ..RealtimeRequest::default()
        });
        assert!(matches!(report.cpu_affinity, Outcome::Failed(_)));
    }

    #[test]
    fn affinity_to_the_current_set_is_applied() {
        // Runs in a thread of its own so the test harness's other threads are unaffected.
        std::thread::spawn(|| {
            let cpus = current_cpu_affinity().unwrap();
            assert!(!cpus.is_empty());
            let report = apply_realtime(&RealtimeRequest {
                cpu_affinity: Some(vec![cpus[0]]),
                ..RealtimeRequest::default()
            });
            assert_eq!(report.cpu_affinity, Outcome::Applied, "{report}");
            assert_eq!(current_cpu_affinity().unwrap(), vec![cpus[0]]);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn report_serializes_with_reasons() {
        let report = RealtimeReport {
            request: RealtimeRequest {
                fifo_priority: Some(80),
                lock_memory: true,
                cpu_affinity: None,
            },
            fifo: Outcome::Failed("Operation not permitted (os error 1)".into()),
            lock_memory: Outcome::Applied,
            cpu_affinity: Outcome::NotRequested,
        };
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["fifo"]["status"], "failed");
        assert_eq!(
            json["fifo"]["reason"],
            "Operation not permitted (os error 1)"
        );
        assert_eq!(json["lock-memory"]["status"], "applied");
        let back: RealtimeReport = serde_json::from_value(json).unwrap();
        assert_eq!(back, report);
        assert_eq!(
            report.to_string(),
            "sched_fifo=80: FAILED (Operation not permitted (os error 1)); mlockall: applied; \
             affinity: not requested"
        );
    }
}
