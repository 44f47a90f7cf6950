//! Per-stage peak memory and CPU time of the bench's own process (the method is in the
//! module docs of [`super`]: `VmHWM` after a reset, else `ru_maxrss`).

/// How a peak was measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MemMethod {
    /// `VmHWM` after resetting it at the stage's start: the peak during the stage.
    HwmReset,
    /// `ru_maxrss`: the process's peak so far (an upper bound for the stage).
    MaxRssSoFar,
    /// Not available on this system.
    Unavailable,
}

impl MemMethod {
    /// The CSV value.
    pub fn name(self) -> &'static str {
        match self {
            MemMethod::HwmReset => "vmhwm_reset",
            MemMethod::MaxRssSoFar => "ru_maxrss_so_far",
            MemMethod::Unavailable => "unavailable",
        }
    }
}

fn status_kib(key: &str) -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with(key))?;
    line[key.len()..].trim_start_matches(':').split_whitespace().next()?.parse().ok()
}

fn reset_hwm() -> bool {
    std::fs::write("/proc/self/clear_refs", b"5").is_ok() && status_kib("VmHWM").is_some()
}

/// User + system CPU seconds of the whole process so far (all threads).
pub fn process_cpu_seconds() -> Option<f64> {
    // SAFETY: as in `maxrss_kib`.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    (rc == 0).then(|| tv(ru.ru_utime) + tv(ru.ru_stime))
}

fn maxrss_kib() -> Option<f64> {
    // SAFETY: getrusage writes into the zeroed struct we own and reads nothing else.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    // Linux reports ru_maxrss in KiB.
    (rc == 0).then_some(ru.ru_maxrss as f64)
}

pub(super) struct MemStart {
    pub(super) rss_kib: Option<f64>,
    reset: bool,
    cpu_s: Option<f64>,
}

impl MemStart {
    pub(super) fn now() -> Self {
        let rss_kib = status_kib("VmRSS");
        MemStart { rss_kib, reset: reset_hwm(), cpu_s: process_cpu_seconds() }
    }
    pub(super) fn cpu_since(&self) -> Option<f64> {
        Some(process_cpu_seconds()? - self.cpu_s?)
    }
    pub(super) fn peak(&self) -> (Option<f64>, MemMethod) {
        if self.reset {
            if let Some(v) = status_kib("VmHWM") {
                return (Some(v), MemMethod::HwmReset);
            }
        }
        match maxrss_kib() {
            Some(v) => (Some(v), MemMethod::MaxRssSoFar),
            None => (None, MemMethod::Unavailable),
        }
    }
}
