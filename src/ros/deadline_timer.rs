//! The step deadline on a timer finer than tokio's.
//!
//! tokio's `sleep_until` runs on a 1 ms wheel and fires up to 1 ms after its deadline
//! (measured with benches/latency at 500 Hz: the deadline at 1.2 ms, the longest step
//! answered 2.19 ms after its observation, in two runs). A thread of its own waits on a
//! condition variable with the deadline as its timeout (a futex timeout: an hrtimer, tens of
//! microseconds) and wakes the arbiter's task through a [`tokio::sync::Notify`]. The arbiter
//! keeps tokio's sleep beside it, so a deadline is never later than before.
//!
//! A wake-up may be stale (for a deadline the step met before it ran out): the arbiter's
//! deadline handler closes only steps whose deadline has passed, so a stale wake-up costs one
//! poll.

use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use tokio::sync::Notify;

#[derive(Debug, Default)]
struct State {
    deadline: Option<Instant>,
    stop: bool,
}

#[derive(Debug, Default)]
struct Shared {
    state: Mutex<State>,
    cv: Condvar,
    notify: Notify,
}

/// See the module docs. Dropping it stops its thread.
#[derive(Debug)]
pub struct DeadlineTimer {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl DeadlineTimer {
    /// Starts the timer's thread (it inherits the caller's scheduling policy, e.g. SCHED_FIFO
    /// under `chrt`). `None` if the thread cannot be spawned (the arbiter then has tokio's
    /// timer alone).
    pub fn start() -> Option<Self> {
        let shared = Arc::new(Shared::default());
        let s = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("bagger-deadline".into())
            .spawn(move || run(&s))
            .ok()?;
        Some(DeadlineTimer {
            shared,
            thread: Some(thread),
        })
    }

    /// Arms the timer for `deadline` (`None`: disarmed); cheap when it is unchanged.
    pub fn set(&self, deadline: Option<Instant>) {
        let mut st = self
            .shared
            .state
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if st.deadline != deadline {
            st.deadline = deadline;
            self.shared.cv.notify_one();
        }
    }

    /// Completes when an armed deadline has passed (or at once after an earlier one passed
    /// while nobody waited: see the module docs on stale wake-ups).
    pub async fn fired(&self) {
        self.shared.notify.notified().await;
    }
}

impl Drop for DeadlineTimer {
    fn drop(&mut self) {
        self.shared
            .state
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .stop = true;
        self.shared.cv.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(s: &Shared) {
    let mut st = s.state.lock().unwrap_or_else(PoisonError::into_inner);
    loop {
        if st.stop {
            return;
        }
        st = match st.deadline {
            None => s.cv.wait(st).unwrap_or_else(PoisonError::into_inner),
            Some(d) => {
                let now = Instant::now();
                if now >= d {
                    st.deadline = None;
                    s.notify.notify_one();
                    continue;
                }
                s.cv.wait_timeout(st, d - now)
                    .unwrap_or_else(PoisonError::into_inner)
                    .0
            }
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn fires_after_its_deadline_and_not_when_disarmed() {
        let t = DeadlineTimer::start().expect("timer thread");
        let d = Instant::now() + Duration::from_millis(3);
        t.set(Some(d));
        t.fired().await;
        assert!(Instant::now() >= d, "fired before its deadline");
        // armed far out, then disarmed: no wake-up comes
        t.set(Some(Instant::now() + Duration::from_secs(10)));
        t.set(None);
        let r = tokio::time::timeout(Duration::from_millis(60), t.fired()).await;
        assert!(r.is_err(), "a disarmed timer woke the task");
        // an earlier deadline replaces a later one (else this waits the 10 s and fails)
        t.set(Some(Instant::now() + Duration::from_secs(10)));
        let d2 = Instant::now() + Duration::from_millis(5);
        t.set(Some(d2));
        let r = tokio::time::timeout(Duration::from_secs(5), t.fired()).await;
        assert!(r.is_ok(), "the replaced deadline did not fire");
        assert!(Instant::now() >= d2, "fired before its deadline");
    }
}
