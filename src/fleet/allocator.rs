//! The fleet's expert allocator without DDS (issue 15): K experts shared by N robots.
//!
//! Each robot's arbiter asks for the expert ([`Request`]) only where its gate needs it, and
//! waits: so every request gets an answer at once, [`Action::Forward`] (to an expert, whose
//! answer then comes back as [`Action::Relay`]) or [`Action::Defer`] (no expert free: the
//! robot takes its safe command and counts an idle step).
//!
//! Assignment, after Fleet-DAgger (Hoque et al., CoRL 2022; `ifl_benchmark`'s
//! `assign_humans`), event by event instead of in synchronous fleet steps:
//! - a free expert goes to the robot that asks (the lowest-numbered free expert);
//! - an expert stays with its robot (the holder) for at least `min_int_steps` of that robot's
//!   steps (counted by the step numbers of its requests; a later episode counts as served):
//!   meanwhile the holder's requests are forwarded and every other robot's is deferred;
//! - after that, each request is a contest: the expert goes to the top [`Priority`] among the
//!   robots asking (the holder's request and the other robots' latest deferred ones, those not
//!   that still ask); a waiting robot that wins gets the expert for its next request;
//! - the holder releases the expert when it stops asking, and an
//!   expert whose answer does not come within `answer_timeout` is freed (the robot's step is
//!   deferred, reason `answer_timeout`).
//!
//! "Stops asking": no request for [`QUIET_PERIODS`] of the robot's own step periods (measured
//! between its requests for consecutive steps), at most `release`; `release` while its period
//! is unknown. A lockstep robot steps in milliseconds and pauses to retrain between episodes:
//! a fixed wait would keep the expert idle for whole episodes of the others.
//!
//! The expert sees its own `(episode, step)` numbering ([`Action::Forward`]'s `as_episode`,
//! `as_step`): a new episode whenever it starts serving another robot or another episode of
//! the same robot (so a stateful expert resets there), steps counting up within it. Robots run
//! the same step numbers at once, and an expert answers each `(episode, step)` once; the
//! answer is relayed with the robot's own numbers.
//!
//! Priorities (higher first; ties broken by a seeded random draw, as Fleet-DAgger's):
//! - [`Priority::Ucb`]: BAgger's margin `ucb - tau` (= mu + k sigma - tau); a robot whose gate
//!   has no estimate (no model yet: NaN) ranks first;
//! - [`Priority::Cur`]: Fleet-DAgger's C-U-R: constraint violation first, then uncertainty
//!   (sigma, else the margin; NaN ranks first), then risk (NaN: 0);
//! - [`Priority::Random`]: a seeded random draw per request.
//!
//! Pure: no DDS, no clock of its own (every call takes `now`), no allocation per event beyond
//! the actions it returns.

use std::cmp::Ordering;
use std::time::{Duration, Instant};

use crate::core::rng::{rng_from_key, uniform, CoreRng};

/// How requests are ranked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Priority {
    Ucb,
    Cur,
    Random,
}

impl Priority {
    pub fn parse(s: &str) -> Option<Priority> {
        match s {
            "ucb" => Some(Priority::Ucb),
            "cur" | "CUR" => Some(Priority::Cur),
            "random" => Some(Priority::Random),
            _ => None,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Priority::Ucb => "ucb",
            Priority::Cur => "cur",
            Priority::Random => "random",
        }
    }
}

/// The allocator's settings.
#[derive(Debug, Clone)]
pub struct AllocatorConfig {
    /// Robots, by index (their names in the DDS wrapper).
    pub robots: usize,
    /// Experts K.
    pub experts: usize,
    pub priority: Priority,
    /// Steps of its robot an expert stays at least.
    pub min_int_steps: u32,
    pub seed: u64,
    /// An expert that has not answered a forwarded request by then is freed.
    pub answer_timeout: Duration,
    /// The longest a robot may go without asking and still count as asking (it holds its
    /// expert and takes part in the contests); see [`QUIET_PERIODS`].
    pub release: Duration,
}

/// One robot's request for the expert, with the gate's inputs it is ranked by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    pub robot: usize,
    pub episode: u32,
    pub step: u32,
    pub ucb: f64,
    pub tau: f64,
    pub sigma: f64,
    /// NaN when unknown.
    pub risk: f64,
    pub constraint: bool,
}

/// Why a step is deferred.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeferReason {
    /// Every expert is with another robot.
    NoExpertFree,
    /// The expert forwarded to did not answer within `answer_timeout`.
    AnswerTimeout,
}

impl DeferReason {
    /// The ExpertDeferral message's `reason`.
    pub fn as_str(self) -> &'static str {
        match self {
            DeferReason::NoExpertFree => "no_expert_free",
            DeferReason::AnswerTimeout => "answer_timeout",
        }
    }
}

/// What to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// The robot's request for `(episode, step)` goes to expert `expert`, numbered
    /// `(as_episode, as_step)` for it.
    Forward {
        expert: usize,
        robot: usize,
        episode: u32,
        step: u32,
        as_episode: u32,
        as_step: u32,
    },
    /// Expert `expert`'s answer goes to robot `robot`, for the robot's `(episode, step)`.
    Relay {
        expert: usize,
        robot: usize,
        episode: u32,
        step: u32,
    },
    /// Robot `robot`'s step `(episode, step)` gets no expert.
    Defer {
        robot: usize,
        episode: u32,
        step: u32,
        reason: DeferReason,
    },
}

/// Per-robot counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RobotCounters {
    pub requests: u64,
    /// Requests forwarded to an expert.
    pub granted: u64,
    /// Requests deferred (idle steps), timeouts included.
    pub deferred: u64,
    /// Expert answers relayed to the robot.
    pub answered: u64,
    /// Forwarded requests the expert did not answer in time.
    pub timeouts: u64,
    /// Times an expert was assigned to the robot (a new hold).
    pub assignments: u64,
}

/// Fleet-wide counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FleetCounters {
    /// Answers for no outstanding request (late, after a timeout, or unknown).
    pub answers_dropped: u64,
    /// Requests from a robot index out of range.
    pub unknown_robot: u64,
    /// Holds handed from one robot to another after `min_int_steps`.
    pub reassignments: u64,
    /// Holds ended because the holder stopped asking.
    pub releases: u64,
}

/// A robot that has not asked for this many of its step periods has stopped asking.
pub const QUIET_PERIODS: u32 = 3;

/// The ranking key: compared lexicographically, higher first.
type Key = [f64; 4];

#[derive(Debug, Clone, Copy)]
struct Ask {
    episode: u32,
    step: u32,
    key: Key,
    at: Instant,
}

#[derive(Debug, Clone, Copy)]
struct Outstanding {
    episode: u32,
    step: u32,
    /// The numbers the expert was sent.
    as_episode: u32,
    as_step: u32,
    sent: Instant,
}

/// An expert's own numbering of what it is asked.
#[derive(Debug, Clone, Copy, Default)]
struct Numbering {
    episode: u32,
    next_step: u32,
    /// The robot and episode its current episode serves.
    serving: Option<(usize, u32)>,
}

#[derive(Debug, Clone, Copy)]
struct Hold {
    robot: usize,
    /// The hold's first step (the robot's next request for a hold won in a contest).
    episode: u32,
    step: u32,
    /// When the holder last asked (or the hold began).
    active: Instant,
    outstanding: Option<Outstanding>,
}

/// The allocator. See the module docs.
pub struct Allocator {
    cfg: AllocatorConfig,
    rng: CoreRng,
    holds: Vec<Option<Hold>>,
    numbering: Vec<Numbering>,
    asks: Vec<Option<Ask>>,
    /// Each robot's step period (a moving average of the time between its requests for
    /// consecutive steps).
    periods: Vec<Option<Duration>>,
    counters: Vec<RobotCounters>,
    fleet: FleetCounters,
}

fn cmp_key(a: &Key, b: &Key) -> Ordering {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.total_cmp(y))
        .find(|o| o.is_ne())
        .unwrap_or(Ordering::Equal)
}

/// A NaN estimate ranks first (the gate knows nothing there).
fn unknown_first(x: f64) -> f64 {
    if x.is_nan() {
        f64::INFINITY
    } else {
        x
    }
}

impl Allocator {
    pub fn new(cfg: AllocatorConfig) -> Allocator {
        Allocator {
            rng: rng_from_key(crate::core::rng::derive(cfg.seed, 0xA110C)),
            holds: vec![None; cfg.experts],
            numbering: vec![Numbering::default(); cfg.experts],
            asks: vec![None; cfg.robots],
            periods: vec![None; cfg.robots],
            counters: vec![RobotCounters::default(); cfg.robots],
            fleet: FleetCounters::default(),
            cfg,
        }
    }

    pub fn config(&self) -> &AllocatorConfig {
        &self.cfg
    }

    pub fn counters(&self) -> &[RobotCounters] {
        &self.counters
    }

    pub fn fleet_counters(&self) -> &FleetCounters {
        &self.fleet
    }

    /// Which robot holds each expert.
    pub fn holders(&self) -> Vec<Option<usize>> {
        self.holds.iter().map(|h| h.map(|h| h.robot)).collect()
    }

    /// The ranking key of a request (its last element the tie-break draw).
    fn key(&mut self, r: &Request) -> Key {
        let tie = uniform(&mut self.rng);
        let margin = unknown_first(r.ucb - r.tau);
        match self.cfg.priority {
            Priority::Ucb => [margin, tie, 0.0, 0.0],
            Priority::Cur => {
                let uncertainty = if r.sigma.is_finite() { r.sigma } else { margin };
                let risk = if r.risk.is_nan() { 0.0 } else { r.risk };
                [f64::from(u8::from(r.constraint)), uncertainty, risk, tie]
            }
            Priority::Random => [tie, 0.0, 0.0, 0.0],
        }
    }

    /// How long `robot` may go without a request and still count as asking.
    fn quiet(&self, robot: usize) -> Duration {
        match self.periods.get(robot).copied().flatten() {
            Some(p) => (p * QUIET_PERIODS).min(self.cfg.release),
            None => self.cfg.release,
        }
    }

    fn held_by(&self, robot: usize) -> Option<usize> {
        self.holds
            .iter()
            .position(|h| h.is_some_and(|h| h.robot == robot))
    }

    /// The hold has run `min_int_steps` of its robot's steps by `(episode, step)`.
    fn served(&self, h: &Hold, episode: u32, step: u32) -> bool {
        episode != h.episode || step.saturating_sub(h.step) >= self.cfg.min_int_steps
    }

    /// The robots asking now that hold no expert, best first.
    fn waiting(&self, now: Instant) -> Vec<(usize, Key)> {
        let mut w: Vec<(usize, Key)> = self
            .asks
            .iter()
            .enumerate()
            .filter_map(|(r, a)| {
                let a = a.as_ref()?;
                (now.saturating_duration_since(a.at) < self.quiet(r) && self.held_by(r).is_none())
                    .then_some((r, a.key))
            })
            .collect();
        w.sort_by(|a, b| cmp_key(&b.1, &a.1));
        w
    }

    fn forward(&mut self, j: usize, r: &Request, now: Instant, out: &mut Vec<Action>) {
        let n = &mut self.numbering[j];
        let serving = Some((r.robot, r.episode));
        if n.serving != serving {
            if n.serving.is_some() {
                n.episode = n.episode.wrapping_add(1);
            }
            n.serving = serving;
            n.next_step = 0;
        }
        let (as_episode, as_step) = (n.episode, n.next_step);
        n.next_step = n.next_step.wrapping_add(1);
        if let Some(h) = self.holds[j].as_mut() {
            h.active = now;
            h.outstanding = Some(Outstanding {
                episode: r.episode,
                step: r.step,
                as_episode,
                as_step,
                sent: now,
            });
        }
        self.counters[r.robot].granted += 1;
        out.push(Action::Forward {
            expert: j,
            robot: r.robot,
            episode: r.episode,
            step: r.step,
            as_episode,
            as_step,
        });
    }

    fn defer(&mut self, robot: usize, episode: u32, step: u32, reason: DeferReason) -> Action {
        self.counters[robot].deferred += 1;
        Action::Defer {
            robot,
            episode,
            step,
            reason,
        }
    }

    /// Expert `j` goes to `robot`, its hold starting at `(episode, step)`.
    fn assign(&mut self, j: usize, robot: usize, episode: u32, step: u32, now: Instant) {
        if self.holds[j].is_some_and(|h| h.robot != robot) {
            self.fleet.reassignments += 1;
        }
        self.counters[robot].assignments += 1;
        self.holds[j] = Some(Hold {
            robot,
            episode,
            step,
            active: now,
            outstanding: None,
        });
    }

    /// A robot asks for the expert. Returns what to send: timeouts found on the way, then this
    /// request's Forward or Defer.
    pub fn on_request(&mut self, r: Request, now: Instant) -> Vec<Action> {
        let mut out = self.on_tick(now);
        if r.robot >= self.cfg.robots {
            self.fleet.unknown_robot += 1;
            return out;
        }
        self.counters[r.robot].requests += 1;
        let key = self.key(&r);
        if let Some(last) = self.asks[r.robot] {
            if last.episode == r.episode && r.step == last.step.wrapping_add(1) {
                let gap = now.saturating_duration_since(last.at);
                let p = &mut self.periods[r.robot];
                *p = Some(p.map_or(gap, |old| (old * 4 + gap) / 5));
            }
        }
        self.asks[r.robot] = Some(Ask {
            episode: r.episode,
            step: r.step,
            key,
            at: now,
        });

        if let Some(j) = self.held_by(r.robot) {
            let Some(h) = self.holds[j] else {
                return out;
            };
            if !self.served(&h, r.episode, r.step) {
                self.forward(j, &r, now, &mut out);
                return out;
            }
            // Served: the top robot asking takes it (the holder, if none ranks above it).
            match self.waiting(now).first() {
                Some(&(q, qk)) if cmp_key(&qk, &key) == Ordering::Greater => {
                    let (qe, qs) = self.next_step_of(q);
                    self.assign(j, q, qe, qs, now);
                    out.push(self.defer(r.robot, r.episode, r.step, DeferReason::NoExpertFree));
                }
                _ => self.forward(j, &r, now, &mut out),
            }
            return out;
        }

        // A free expert.
        if let Some(j) = self.holds.iter().position(Option::is_none) {
            self.assign(j, r.robot, r.episode, r.step, now);
            self.forward(j, &r, now, &mut out);
            return out;
        }

        // A served hold with nothing outstanding, the one whose holder ranks lowest, is
        // contested by the robots asking (this one among them).
        let contested = (0..self.holds.len())
            .filter_map(|j| {
                let h = self.holds[j]?;
                let a = self.asks[h.robot]?;
                (h.outstanding.is_none() && self.served(&h, a.episode, a.step))
                    .then_some((j, a.key))
            })
            .min_by(|a, b| cmp_key(&a.1, &b.1));
        if let Some((j, holder_key)) = contested {
            if let Some(&(q, qk)) = self.waiting(now).first() {
                if cmp_key(&qk, &holder_key) == Ordering::Greater {
                    if q == r.robot {
                        self.assign(j, q, r.episode, r.step, now);
                        self.forward(j, &r, now, &mut out);
                        return out;
                    }
                    let (qe, qs) = self.next_step_of(q);
                    self.assign(j, q, qe, qs, now);
                }
            }
        }
        out.push(self.defer(r.robot, r.episode, r.step, DeferReason::NoExpertFree));
        out
    }

    /// The step after a robot's last request (where a hold it won while waiting begins).
    fn next_step_of(&self, robot: usize) -> (u32, u32) {
        self.asks[robot].map_or((0, 0), |a| (a.episode, a.step.saturating_add(1)))
    }

    /// Expert `expert` answered `(episode, step)` (its own numbers, see [`Action::Forward`]):
    /// relayed to the robot it was asked for, when that request is still outstanding;
    /// anything else is dropped.
    pub fn on_answer(
        &mut self,
        expert: usize,
        episode: u32,
        step: u32,
        now: Instant,
    ) -> Vec<Action> {
        let mut out = self.on_tick(now);
        let hold = self.holds.get_mut(expert).and_then(Option::as_mut);
        match hold {
            Some(h)
                if h.outstanding
                    .is_some_and(|o| o.as_episode == episode && o.as_step == step) =>
            {
                let o = h.outstanding.take();
                h.active = now;
                let robot = h.robot;
                self.counters[robot].answered += 1;
                if let Some(o) = o {
                    out.push(Action::Relay {
                        expert,
                        robot,
                        episode: o.episode,
                        step: o.step,
                    });
                }
            }
            _ => self.fleet.answers_dropped += 1,
        }
        out
    }

    /// The clock moved: frees experts whose answer is overdue (deferring that step) and those
    /// whose holder stopped asking.
    pub fn on_tick(&mut self, now: Instant) -> Vec<Action> {
        let mut out = Vec::new();
        for j in 0..self.holds.len() {
            let Some(h) = self.holds[j] else {
                continue;
            };
            match h.outstanding {
                Some(o) if now.saturating_duration_since(o.sent) >= self.cfg.answer_timeout => {
                    self.holds[j] = None;
                    self.counters[h.robot].timeouts += 1;
                    let d = self.defer(h.robot, o.episode, o.step, DeferReason::AnswerTimeout);
                    out.push(d);
                }
                None if now.saturating_duration_since(h.active) >= self.quiet(h.robot) => {
                    self.holds[j] = None;
                    self.fleet.releases += 1;
                }
                _ => {}
            }
        }
        out
    }

    /// When [`on_tick`](Self::on_tick) next has something to do.
    pub fn next_deadline(&self) -> Option<Instant> {
        self.holds
            .iter()
            .flatten()
            .map(|h| match h.outstanding {
                Some(o) => o.sent + self.cfg.answer_timeout,
                None => h.active + self.quiet(h.robot),
            })
            .min()
    }
}
