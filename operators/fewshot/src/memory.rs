//! This process's memory as Linux reports it, for the benchmarks, the profiling examples and
//! the tests that hold memory bounded.

/// A `/proc/self/status` field in KiB (`"VmRSS:"`, the resident set; `"VmHWM:"`, its
/// high-water mark); `None` where it cannot be read (not Linux).
pub fn status_kib(key: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(key))?;
    line[key.len()..]
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}
