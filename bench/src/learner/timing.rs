//! Timing one operation: mean wall time per call after a warm-up, and the cores it kept busy.

use std::time::Instant;

use super::LearnerBenchError;

/// CPU seconds (user + system) this process has used so far, summed over its threads.
fn process_cpu_seconds() -> Result<f64, LearnerBenchError> {
    // SAFETY: getrusage only writes into the struct it is handed.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return Err(LearnerBenchError::CpuTime(std::io::Error::last_os_error()));
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Ok(secs(usage.ru_utime) + secs(usage.ru_stime))
}

/// What [`time_calls`] measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Timed {
    /// Calls timed (the warm-up call not counted).
    pub calls: u64,
    /// Mean wall seconds of one call.
    pub seconds_per_call: f64,
    /// The process's CPU seconds over the wall seconds while timed.
    pub cores_busy: f64,
}

/// Time `f` for at least `seconds` (and at least 2 calls) after one untimed warm-up call.
pub(crate) fn time_calls(
    seconds: f64,
    mut f: impl FnMut() -> Result<(), LearnerBenchError>,
) -> Result<Timed, LearnerBenchError> {
    f()?;
    let (start, cpu_start, mut calls) = (Instant::now(), process_cpu_seconds()?, 0u64);
    while calls < 2 || start.elapsed().as_secs_f64() < seconds {
        f()?;
        calls += 1;
    }
    let wall = start.elapsed().as_secs_f64();
    Ok(Timed {
        calls,
        seconds_per_call: wall / calls as f64,
        cores_busy: (process_cpu_seconds()? - cpu_start) / wall,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zero_budget_still_times_two_calls_after_the_warm_up() {
        let mut n = 0;
        let t = time_calls(0.0, || {
            n += 1;
            Ok(())
        })
        .unwrap();
        assert_eq!((t.calls, n), (2, 3));
        assert!(t.seconds_per_call >= 0.0 && t.cores_busy >= 0.0, "{t:?}");
    }

    #[test]
    fn an_error_of_the_timed_call_is_returned() {
        let err = time_calls(1.0, || {
            Err(LearnerBenchError::CpuTime(std::io::Error::other("refused")))
        });
        assert!(matches!(err, Err(LearnerBenchError::CpuTime(_))));
    }
}
