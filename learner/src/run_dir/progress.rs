//! The progress view of a training run: an indicatif bar over env steps when stdout is a
//! terminal, periodic `tracing` info lines otherwise (CI, `docker logs`), with the same message:
//! phase, env steps/s, updates/s, graph coverage and the last loss.
//!
//! Phases are those of `shared/spec/skild.md` §1.1–1.2: random pre-fill, warm-up (dynamics or
//! lower warm-up), skill learning, task learning. Rates are smoothed over reports; every method
//! that needs the clock has an `_at(now)` form so tests feed their own instants.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Where the run is in its schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Random graph and primitive actions fill the replay (`train.init_random_steps`).
    PreFill,
    /// Dynamics warm-up (learned graphs) or lower warm-up (ground-truth graphs).
    WarmUp,
    /// Reward-free skill learning.
    Skills,
    /// Downstream task learning with frozen skills.
    Task,
}

impl Phase {
    /// The name shown to the user.
    pub fn name(self) -> &'static str {
        match self {
            Phase::PreFill => "pre-fill",
            Phase::WarmUp => "warm-up",
            Phase::Skills => "skills",
            Phase::Task => "task",
        }
    }
}

/// What the trainer reports at each progress tick.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgressSnapshot {
    /// Env steps so far (the bar's position).
    pub env_steps: u64,
    /// Gradient updates so far, all kinds together.
    pub updates: u64,
    /// Current phase.
    pub phase: Phase,
    /// Graph history rows filled and its capacity (`upper.action_space_n`), §2.2.
    pub graph_coverage: Option<(usize, usize)>,
    /// The most recent loss worth showing, as (metric name, value).
    pub last_loss: Option<(String, f64)>,
}

/// Env steps/s and updates/s, smoothed over reports.
#[derive(Debug, Clone, Default)]
pub struct RateMeter {
    last: Option<(Instant, u64, u64)>,
    rates: Option<(f64, f64)>,
}

/// Weight of the newest interval in the smoothed rate.
const RATE_SMOOTHING: f64 = 0.3;

/// Shortest interval a rate is measured over. Reports can come in bursts (a vector step of
/// random play takes microseconds, the dynamics update after it seconds); a rate taken over one
/// such burst would read millions of env steps/s, so reports closer than this add up first.
const MIN_RATE_INTERVAL: Duration = Duration::from_secs(1);

impl RateMeter {
    /// Record counters at `now`; returns (env steps/s, updates/s), `None` until
    /// [`MIN_RATE_INTERVAL`] has passed since the first report.
    pub fn observe(&mut self, now: Instant, env_steps: u64, updates: u64) -> Option<(f64, f64)> {
        if let Some((then, steps0, updates0)) = self.last {
            let elapsed = now.saturating_duration_since(then);
            if elapsed < MIN_RATE_INTERVAL {
                return self.rates;
            }
            let dt = elapsed.as_secs_f64();
            let fresh = (
                env_steps.saturating_sub(steps0) as f64 / dt,
                updates.saturating_sub(updates0) as f64 / dt,
            );
            self.rates = Some(match self.rates {
                None => fresh,
                Some((s, u)) => (
                    s + RATE_SMOOTHING * (fresh.0 - s),
                    u + RATE_SMOOTHING * (fresh.1 - u),
                ),
            });
        }
        self.last = Some((now, env_steps, updates));
        self.rates
    }
}

/// The one-line status: `skills | 1.2k env/s | 35.0 upd/s | graphs 37/256 (14%) | losses/x 0.1234`.
pub fn progress_message(snap: &ProgressSnapshot, rates: Option<(f64, f64)>) -> String {
    let mut parts = vec![snap.phase.name().to_string()];
    match rates {
        Some((steps, updates)) => {
            parts.push(format!("{} env/s", human(steps)));
            parts.push(format!("{updates:.1} upd/s"));
        }
        None => parts.push("-- env/s".into()),
    }
    if let Some((filled, capacity)) = snap.graph_coverage {
        let pct = if capacity == 0 {
            0.0
        } else {
            100.0 * filled as f64 / capacity as f64
        };
        parts.push(format!("graphs {filled}/{capacity} ({pct:.0}%)"));
    }
    if let Some((name, value)) = &snap.last_loss {
        parts.push(format!("{name} {value:.4}"));
    }
    parts.join(" | ")
}

/// 950 → "950", 12_300 → "12.3k", 4_500_000 → "4.50M".
fn human(x: f64) -> String {
    match x.abs() {
        a if a >= 1e6 => format!("{:.2}M", x / 1e6),
        a if a >= 1e4 => format!("{:.1}k", x / 1e3),
        _ => format!("{x:.0}"),
    }
}

/// Where the progress goes.
enum Output {
    Bar(ProgressBar),
    Log {
        every: Duration,
        last: Option<Instant>,
    },
}

/// The progress view over `total` env steps.
pub struct ProgressView {
    output: Output,
    total: u64,
    rates: RateMeter,
}

impl ProgressView {
    /// A bar if stdout is a terminal, else an info line every 30 s.
    pub fn auto(total_env_steps: u64) -> Self {
        if std::io::stdout().is_terminal() {
            Self::bar(total_env_steps, ProgressDrawTarget::stdout())
        } else {
            Self::log_lines(total_env_steps, Duration::from_secs(30))
        }
    }

    /// An indicatif bar drawn to `target`.
    pub fn bar(total_env_steps: u64, target: ProgressDrawTarget) -> Self {
        let bar = ProgressBar::with_draw_target(Some(total_env_steps), target);
        let style = ProgressStyle::with_template(
            "[{elapsed_precise}] {bar:30.cyan/blue} {human_pos}/{human_len} env steps (eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> ");
        bar.set_style(style);
        ProgressView {
            output: Output::Bar(bar),
            total: total_env_steps,
            rates: RateMeter::default(),
        }
    }

    /// Plain `tracing` info lines, at most one per `every`.
    pub fn log_lines(total_env_steps: u64, every: Duration) -> Self {
        ProgressView {
            output: Output::Log { every, last: None },
            total: total_env_steps,
            rates: RateMeter::default(),
        }
    }

    /// Report progress now.
    pub fn update(&mut self, snap: &ProgressSnapshot) {
        self.update_at(Instant::now(), snap);
    }

    /// Report progress at `now`; returns the line if one was logged (log mode).
    pub fn update_at(&mut self, now: Instant, snap: &ProgressSnapshot) -> Option<String> {
        let message = progress_message(snap, self.rates.observe(now, snap.env_steps, snap.updates));
        match &mut self.output {
            Output::Bar(bar) => {
                bar.set_position(snap.env_steps);
                bar.set_message(message);
                None
            }
            Output::Log { every, last } => {
                if last.is_some_and(|t| now.saturating_duration_since(t) < *every) {
                    return None;
                }
                *last = Some(now);
                let pct = 100.0 * snap.env_steps as f64 / self.total.max(1) as f64;
                let line = format!(
                    "{}/{} env steps ({pct:.1}%) | {message}",
                    snap.env_steps, self.total
                );
                tracing::info!(target: "skild::progress", "{line}");
                Some(line)
            }
        }
    }

    /// Run `f` (e.g. printing) with the bar cleared, so output does not tear it.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.output {
            Output::Bar(bar) => bar.suspend(f),
            Output::Log { .. } => f(),
        }
    }

    /// End the view with a final message, keeping the bar where it stopped (on screen / logged).
    pub fn finish(&mut self, message: &str) {
        match &self.output {
            Output::Bar(bar) => bar.abandon_with_message(message.to_string()),
            Output::Log { .. } => tracing::info!(target: "skild::progress", "{message}"),
        }
    }

    /// The bar's position and message (bar mode), for callers that mirror it elsewhere.
    pub fn bar_state(&self) -> Option<(u64, String)> {
        match &self.output {
            Output::Bar(bar) => Some((bar.position(), bar.message())),
            Output::Log { .. } => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap(env_steps: u64, updates: u64) -> ProgressSnapshot {
        ProgressSnapshot {
            env_steps,
            updates,
            phase: Phase::Skills,
            graph_coverage: Some((37, 256)),
            last_loss: Some(("losses/dynamics".into(), 0.123456)),
        }
    }

    #[test]
    fn message_shows_phase_rates_coverage_and_loss() {
        let msg = progress_message(&snap(0, 0), Some((12_345.0, 34.96)));
        assert_eq!(
            msg,
            "skills | 12.3k env/s | 35.0 upd/s | graphs 37/256 (14%) | losses/dynamics 0.1235"
        );
        let first = ProgressSnapshot {
            graph_coverage: None,
            last_loss: None,
            phase: Phase::PreFill,
            ..snap(0, 0)
        };
        assert_eq!(progress_message(&first, None), "pre-fill | -- env/s");
    }

    #[test]
    fn rates_come_from_counter_deltas() {
        let t0 = Instant::now();
        let mut meter = RateMeter::default();
        assert_eq!(meter.observe(t0, 0, 0), None);
        let (steps, updates) = meter
            .observe(t0 + Duration::from_secs(2), 2_000, 400)
            .unwrap();
        assert_eq!((steps, updates), (1_000.0, 200.0));
        // Next interval at 2000 steps/s: smoothed 1000 + 0.3·(2000 − 1000).
        let (steps, _) = meter
            .observe(t0 + Duration::from_secs(3), 4_000, 600)
            .unwrap();
        assert!((steps - 1_300.0).abs() < 1e-9, "{steps}");
    }

    #[test]
    fn log_mode_writes_at_most_one_line_per_interval() {
        let t0 = Instant::now();
        let mut view = ProgressView::log_lines(10_000, Duration::from_secs(30));
        let first = view.update_at(t0, &snap(100, 0)).unwrap();
        assert!(
            first.starts_with("100/10000 env steps (1.0%) | skills"),
            "{first}"
        );
        assert_eq!(
            view.update_at(t0 + Duration::from_secs(10), &snap(200, 5)),
            None
        );
        // The silent tick still feeds the rates: 10 steps/s, then 3000/21 s smoothed to ≈ 50.
        let later = view
            .update_at(t0 + Duration::from_secs(31), &snap(3_200, 65))
            .unwrap();
        assert!(
            later.contains("3200/10000") && later.contains("| 50 env/s | 1.2 upd/s"),
            "{later}"
        );
    }

    #[test]
    fn rates_are_measured_over_at_least_a_second() {
        let mut meter = RateMeter::default();
        let t0 = Instant::now();
        assert_eq!(meter.observe(t0, 0, 0), None);
        // A burst: 20 env steps in 10 µs, then the slow update that follows it.
        assert_eq!(meter.observe(t0 + Duration::from_micros(10), 20, 0), None);
        let (steps, updates) = meter
            .observe(t0 + Duration::from_secs(4), 20, 4)
            .expect("a rate after 4 s");
        assert!((steps - 5.0).abs() < 1e-9, "{steps}");
        assert!((updates - 1.0).abs() < 1e-9, "{updates}");
    }

    #[test]
    fn bar_mode_tracks_env_steps_and_message() {
        let mut view = ProgressView::bar(1_000, ProgressDrawTarget::hidden());
        let t0 = Instant::now();
        view.update_at(t0, &snap(10, 0));
        view.update_at(t0 + Duration::from_secs(1), &snap(510, 20));
        let (pos, msg) = view.bar_state().unwrap();
        assert_eq!(pos, 510);
        assert!(msg.starts_with("skills | 500 env/s | 20.0 upd/s"), "{msg}");
    }
}
