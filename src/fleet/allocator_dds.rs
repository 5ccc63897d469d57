//! `bagger allocator` on DDS: the thin wrapper around [`Allocator`] (issue 15).
//!
//! For each robot R of `robots`: subscribes `/R/expert/request` (bagger_msgs/ExpertRequest),
//! publishes `/R/expert/command` (the expert's answer, relayed unchanged) and
//! `/R/expert/deferred` (bagger_msgs/ExpertDeferral). For each expert j < `experts`: publishes
//! `/fleet/expert_<j>/expert/request` (the robot's request, forwarded unchanged) and
//! subscribes `/fleet/expert_<j>/expert/command`; a forwarded request carries the expert's own
//! `(episode, step)` numbering and the answer goes back with the robot's (see
//! [`super::allocator`]). `/diagnostics` once a second (one status per
//! robot with its counters, one for the experts); at shutdown one line per robot:
//! `robot R granted G deferred D answered A`.

use std::time::{Duration, Instant};

use futures::stream::{select_all, BoxStream, StreamExt};
use ros2_client::{NodeOptions, ParameterValue, Publisher, Subscription};

use super::allocator::{Action, Allocator, AllocatorConfig, Priority, Request};
use crate::msgs::{
    Command, DiagnosticArray, DiagnosticStatus, ExpertDeferral, ExpertRequest, Header, KeyValue,
};
use crate::ros::args::{NodeIdentity, RosArgs};
use crate::ros::params::{Constraint, ParamSet, ParamSpec, Range};
use crate::ros::{init_logging, open_node, publisher, qos, subscription, RosError, Spinner};

/// Default node name.
pub const NODE_NAME: &str = "bagger_allocator";

/// The allocator's declared parameters.
pub fn param_specs() -> Vec<ParamSpec> {
    use ParameterValue as P;
    let s = |name, default, constraint, description| ParamSpec {
        name,
        default,
        description,
        runtime: false,
        constraint,
    };
    let ms = |r: Range| Constraint::Number {
        range: r,
        unit: "ms",
    };
    vec![
        s(
            "robots",
            P::StringArray(vec![]),
            Constraint::Any,
            "the robots' names (their namespaces without '/'), e.g. ['robot_0','robot_1']",
        ),
        s(
            "experts",
            P::Integer(1),
            Constraint::num(Range::closed(1.0, 1000.0)),
            "experts K: /fleet/expert_<j> for j < K",
        ),
        s(
            "priority",
            P::String("ucb".into()),
            Constraint::OneOf(&["ucb", "cur", "random"]),
            "ucb: BAgger's margin ucb - tau; cur: Fleet-DAgger's constraint, uncertainty, risk; random: seeded",
        ),
        s(
            "min_int_steps",
            P::Integer(10),
            Constraint::num(Range::closed(0.0, 1e9)),
            "steps of its robot an expert stays at least before it is reassigned",
        ),
        s(
            "seed",
            P::Integer(0),
            Constraint::num(Range::closed(0.0, 1e18)),
            "seed of the random priority and of the tie-breaks",
        ),
        s(
            "answer_timeout_ms",
            P::Double(1000.0),
            ms(Range::above(0.0, 3_600_000.0)),
            "an expert that has not answered a forwarded request by then is freed",
        ),
        s(
            "release_ms",
            P::Double(200.0),
            ms(Range::above(0.0, 3_600_000.0)),
            "a robot that has not asked for 3 of its step periods (at most this long; this long while its period is unknown) releases its expert",
        ),
    ]
}

/// What `bagger allocator` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct AllocatorOptions {
    /// The command line (its `--ros-args` blocks are read).
    pub argv: Vec<String>,
}

/// The checked parameters.
#[derive(Debug, Clone)]
pub struct AllocatorSettings {
    pub robots: Vec<String>,
    pub config: AllocatorConfig,
}

fn bad(name: &str, why: String) -> RosError {
    RosError::Config(format!("{name}: {why}"))
}

impl AllocatorSettings {
    pub fn from_params(p: &ParamSet) -> Result<AllocatorSettings, RosError> {
        for spec in param_specs() {
            let v = p
                .get(spec.name)
                .ok_or_else(|| bad(spec.name, "not declared".into()))?;
            spec.check(v)?;
        }
        let robots = match p.get("robots") {
            Some(ParameterValue::StringArray(a)) => a.clone(),
            _ => return Err(bad("robots", "expected a string array".into())),
        };
        if robots.is_empty() {
            return Err(bad(
                "robots",
                "empty: name the robots, e.g. robots:=\"['robot_0','robot_1']\"".into(),
            ));
        }
        for (i, r) in robots.iter().enumerate() {
            let ok = !r.is_empty()
                && r.split('/').all(|part| {
                    !part.is_empty()
                        && !part.starts_with(|c: char| c.is_ascii_digit())
                        && part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                });
            if !ok {
                return Err(bad(
                    "robots",
                    format!("{r:?} is not a namespace name (letters, digits, '_', '/')"),
                ));
            }
            if robots[..i].contains(r) {
                return Err(bad("robots", format!("{r:?} twice")));
            }
        }
        let priority_s = p.string("priority")?;
        let priority = Priority::parse(&priority_s)
            .ok_or_else(|| bad("priority", format!("{priority_s:?}: ucb|cur|random")))?;
        let millis = |name: &str| -> Result<Duration, RosError> {
            let v = p.f64(name)?;
            Duration::try_from_secs_f64(v / 1e3).map_err(|e| bad(name, format!("{v} ms: {e}")))
        };
        let min_int_steps = u32::try_from(p.usize("min_int_steps")?)
            .map_err(|e| bad("min_int_steps", e.to_string()))?;
        Ok(AllocatorSettings {
            config: AllocatorConfig {
                robots: robots.len(),
                experts: p.usize("experts")?,
                priority,
                min_int_steps,
                seed: p.usize("seed")? as u64,
                answer_timeout: millis("answer_timeout_ms")?,
                release: millis("release_ms")?,
            },
            robots,
        })
    }
}

/// The allocator's request for a received ExpertRequest of robot `robot`.
pub fn request_of(robot: usize, m: &ExpertRequest) -> Request {
    Request {
        robot,
        episode: m.episode,
        step: m.step,
        ucb: m.ucb,
        tau: m.tau,
        sigma: m.sigma,
        risk: m.risk,
        constraint: m.constraint,
    }
}

/// The diagnostics: one status per robot, one for the experts.
pub fn diagnostics(fqn: &str, robots: &[String], a: &Allocator) -> DiagnosticArray {
    let kv = |k: &str, v: String| KeyValue {
        key: k.to_owned(),
        value: v,
    };
    let holders = a.holders();
    let mut status: Vec<DiagnosticStatus> = robots
        .iter()
        .zip(a.counters())
        .enumerate()
        .map(|(i, (name, c))| {
            let holds: Vec<String> = holders
                .iter()
                .enumerate()
                .filter(|(_, h)| **h == Some(i))
                .map(|(j, _)| j.to_string())
                .collect();
            DiagnosticStatus {
                level: 0,
                name: format!("{fqn}: {name}"),
                message: if holds.is_empty() {
                    "no expert".to_owned()
                } else {
                    format!("expert {}", holds.join(","))
                },
                hardware_id: name.clone(),
                values: vec![
                    kv("requests", c.requests.to_string()),
                    kv("granted", c.granted.to_string()),
                    kv("deferred", c.deferred.to_string()),
                    kv("answered", c.answered.to_string()),
                    kv("timeouts", c.timeouts.to_string()),
                    kv("assignments", c.assignments.to_string()),
                ],
            }
        })
        .collect();
    let f = a.fleet_counters();
    let cfg = a.config();
    status.push(DiagnosticStatus {
        level: 0,
        name: format!("{fqn}: experts"),
        message: format!(
            "{} of {} busy",
            holders.iter().flatten().count(),
            holders.len()
        ),
        hardware_id: String::new(),
        values: vec![
            kv("priority", cfg.priority.as_str().to_owned()),
            kv("min_int_steps", cfg.min_int_steps.to_string()),
            kv(
                "holders",
                holders
                    .iter()
                    .map(|h| h.map_or("-".to_owned(), |r| robots[r].clone()))
                    .collect::<Vec<_>>()
                    .join(","),
            ),
            kv("reassignments", f.reassignments.to_string()),
            kv("releases", f.releases.to_string()),
            kv("answers_dropped", f.answers_dropped.to_string()),
        ],
    });
    DiagnosticArray {
        header: Header::now(""),
        status,
    }
}

/// The per-robot summary lines logged at shutdown.
pub fn summary_lines(robots: &[String], a: &Allocator) -> Vec<String> {
    robots
        .iter()
        .zip(a.counters())
        .map(|(r, c)| {
            format!(
                "robot {r} granted {} deferred {} answered {}",
                c.granted, c.deferred, c.answered
            )
        })
        .collect()
}

enum Event {
    Request(usize, Result<ExpertRequest, String>),
    Answer(usize, Result<Command, String>),
}

struct RobotIo {
    request: Subscription<ExpertRequest>,
    command: Publisher<Command>,
    deferred: Publisher<ExpertDeferral>,
}

struct ExpertIo {
    request: Publisher<ExpertRequest>,
    command: Subscription<Command>,
}

/// Runs the allocator node until Ctrl-C or SIGTERM.
pub async fn run_allocator(opts: AllocatorOptions) -> Result<(), RosError> {
    let (ros, _) = RosArgs::parse(&opts.argv)?;
    init_logging(ros.log_level.as_deref());
    crate::ros::limit_message_sizes(crate::ros::MAX_SAMPLE_BYTES);
    let id = NodeIdentity::new(&ros, NODE_NAME);
    let fqn = id.fully_qualified_name();
    let specs = param_specs();
    let params = ParamSet::load(&specs, &ros.params, &fqn)?;
    for (name, origin) in &params.ignored {
        log::warn!("{origin}: {name} is not a parameter of {NODE_NAME}; ignored");
    }
    let settings = AllocatorSettings::from_params(&params)?;
    let mut options = NodeOptions::new().enable_rosout(true);
    for (name, v) in params.iter() {
        options = options.declare_parameter(name, v.clone());
    }
    let initial: std::collections::BTreeMap<String, ParameterValue> =
        params.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    options = options.parameter_validator(Box::new(move |name, v| {
        if initial.get(name) == Some(v) {
            return Ok(());
        }
        Err(format!(
            "{name} cannot be changed while bagger allocator runs"
        ))
    }));
    let (_ctx, mut node) = open_node(&id, options)?;
    let remaps = ros.remaps.clone();
    let n = &mut node;
    let depth = qos::reliable(qos::COMMAND_DEPTH);
    let mut robots = Vec::new();
    for r in &settings.robots {
        let (_, request) = subscription::<ExpertRequest>(
            n,
            &id,
            &remaps,
            &format!("/{r}/expert/request"),
            depth.clone(),
        )?;
        let (_, command) = publisher::<Command>(
            n,
            &id,
            &remaps,
            &format!("/{r}/expert/command"),
            depth.clone(),
        )?;
        let (_, deferred) = publisher::<ExpertDeferral>(
            n,
            &id,
            &remaps,
            &format!("/{r}/expert/deferred"),
            depth.clone(),
        )?;
        robots.push(RobotIo {
            request,
            command,
            deferred,
        });
    }
    let mut experts = Vec::new();
    for j in 0..settings.config.experts {
        let (_, request) = publisher::<ExpertRequest>(
            n,
            &id,
            &remaps,
            &format!("/fleet/expert_{j}/expert/request"),
            depth.clone(),
        )?;
        let (_, command) = subscription::<Command>(
            n,
            &id,
            &remaps,
            &format!("/fleet/expert_{j}/expert/command"),
            depth.clone(),
        )?;
        experts.push(ExpertIo { request, command });
    }
    let (_, diag_pub) = publisher::<DiagnosticArray>(
        n,
        &id,
        &remaps,
        "/diagnostics",
        qos::reliable(qos::DIAGNOSTICS_DEPTH),
    )?;
    let spinner = Spinner::start(&mut node)?;
    let cfg = settings.config.clone();
    log::info!(
        "{fqn} up: {} robots ({}), {} experts, priority {}, min_int_steps {}, answer timeout {:.0} ms, release {:.0} ms",
        settings.robots.len(),
        settings.robots.join(", "),
        cfg.experts,
        cfg.priority.as_str(),
        cfg.min_int_steps,
        cfg.answer_timeout.as_secs_f64() * 1e3,
        cfg.release.as_secs_f64() * 1e3,
    );
    let mut alloc = Allocator::new(cfg);
    let names = settings.robots.clone();
    let mut malformed: u64 = 0;

    {
        let mut streams: Vec<BoxStream<'_, Event>> = Vec::new();
        for (i, r) in robots.iter().enumerate() {
            streams.push(
                r.request
                    .async_stream()
                    .map(move |m| {
                        Event::Request(i, m.map(|(m, _)| m).map_err(|e| format!("{e:?}")))
                    })
                    .boxed(),
            );
        }
        for (j, x) in experts.iter().enumerate() {
            streams.push(
                x.command
                    .async_stream()
                    .map(move |m| Event::Answer(j, m.map(|(m, _)| m).map_err(|e| format!("{e:?}"))))
                    .boxed(),
            );
        }
        let mut events = select_all(streams);
        // The last request of each robot (forwarded as it came), the answers as they come.
        let mut last_request: Vec<Option<ExpertRequest>> = vec![None; names.len()];
        let mut diag_tick = tokio::time::interval(Duration::from_secs(1));
        diag_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let ctrl_c = crate::ros::shutdown_signal();
        tokio::pin!(ctrl_c);
        loop {
            let deadline = alloc.next_deadline();
            let sleep = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(tokio::time::Instant::from_std(d)).await,
                    None => std::future::pending().await,
                }
            };
            let (actions, answer) = tokio::select! {
                biased;
                _ = &mut ctrl_c => break,
                Some(ev) = events.next() => match ev {
                    Event::Request(i, Ok(m)) => {
                        if !m.robot.is_empty() && m.robot != names[i] {
                            log::debug!("request on /{}/expert/request names robot {:?}", names[i], m.robot);
                        }
                        let acts = alloc.on_request(request_of(i, &m), Instant::now());
                        last_request[i] = Some(m);
                        (acts, None)
                    }
                    Event::Answer(j, Ok(c)) => {
                        let acts = alloc.on_answer(j, c.episode, c.step, Instant::now());
                        (acts, Some(c))
                    }
                    Event::Request(_, Err(e)) | Event::Answer(_, Err(e)) => {
                        malformed += 1;
                        if malformed % 100 == 1 {
                            log::warn!("unreadable message ({malformed} so far): {e}");
                        }
                        continue;
                    }
                },
                _ = sleep => (alloc.on_tick(Instant::now()), None),
                _ = diag_tick.tick() => {
                    if let Err(e) = diag_pub.publish(diagnostics(&fqn, &names, &alloc)) {
                        log::warn!("publishing diagnostics: {e:?}");
                    }
                    continue;
                }
            };
            for a in actions {
                match a {
                    Action::Forward {
                        expert,
                        robot,
                        as_episode,
                        as_step,
                        ..
                    } => {
                        if let Some(mut m) = last_request[robot].clone() {
                            m.episode = as_episode;
                            m.step = as_step;
                            if let Err(e) = experts[expert].request.publish(m) {
                                log::error!("forwarding to expert {expert}: {e:?}");
                            }
                        }
                    }
                    Action::Relay {
                        robot,
                        episode,
                        step,
                        ..
                    } => {
                        if let Some(mut c) = answer.clone() {
                            c.episode = episode;
                            c.step = step;
                            if let Err(e) = robots[robot].command.publish(c) {
                                log::error!("relaying to {}: {e:?}", names[robot]);
                            }
                        }
                    }
                    Action::Defer {
                        robot,
                        episode,
                        step,
                        reason,
                    } => {
                        let d = ExpertDeferral {
                            header: Header::now(""),
                            episode,
                            step,
                            reason: reason.as_str().to_owned(),
                        };
                        if let Err(e) = robots[robot].deferred.publish(d) {
                            log::error!("deferring {}: {e:?}", names[robot]);
                        }
                    }
                }
            }
        }
    }
    for line in summary_lines(&names, &alloc) {
        log::info!("{line}");
    }
    drop((robots, experts, diag_pub));
    spinner.stop(node).await;
    Ok(())
}
