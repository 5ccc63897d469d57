//! The latency bench's Rust nodes (`cargo build --release --example latency_probe`):
//!
//! - `latency_probe relay`: a relay that does no work. It subscribes to what the arbiter
//!   subscribes to (`observation`, `expert/command`) and answers each observation at once on
//!   `relay/command` (with the expert's latest command): one DDS hop on the arbiter's stack
//!   (ros2-client, the same tokio runtime and select loop), the floor the arbiter is held to.
//! - `latency_probe relay relay2/command`: the same relay on another output topic (a second
//!   process, `RELAY2=1` in run.sh): the control. Two identical processes that do no work
//!   still miss different deadlines on a shared machine; how many the second misses that the
//!   first does not is the floor of the arbiter's "missed by the arbiter only" count.
//! - `latency_probe probe SECONDS RATE`: the measuring node. It trains the arbiter's model with
//!   one short episode, then publishes an observation and the expert's command at RATE Hz for
//!   SECONDS, and times each step from the observation's publication to the receipt of the
//!   arbiter's `command` and of each relay's command, in this process (one clock). Classes as
//!   in iRobot's ros2-performance: late (> min(0.2 period, 5 ms)), too late (> one period),
//!   lost (never received). Prints a table, the arbiter's own step time from `/diagnostics`,
//!   and one `summary:` line.
//!
//! Run inside an isolated network namespace: benches/latency/run.sh.

use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use futures::StreamExt;
use ros2_client::{NodeOptions, Publisher};

use bagger::msgs::{ArbiterStatus, Command, DiagnosticArray, EpisodeEvent, Header, Observation};
use bagger::ros::args::{NodeIdentity, RosArgs};
use bagger::ros::{init_logging, open_node, publisher, qos, subscription, Spinner};

const OBS_DIM: usize = 10;
const ACT_DIM: usize = 2;
/// Steps of the training episode (and the length of the trajectory the measured run cycles
/// through, so that its states are near D and the novice acts on part of them).
const TRAIN_STEPS: u32 = 60;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if std::env::var_os("ROS_DISTRO").is_none() {
        std::env::set_var("ROS_DISTRO", "jazzy");
    }
    // The runtime `bagger arbiter` runs on (src/cli/mod.rs): the node's future on this
    // thread, the spinner on two workers.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let r = match args.first().map(String::as_str) {
        Some("relay") => rt.block_on(relay(args.get(1).map_or("relay/command", String::as_str))),
        Some("probe") => {
            let seconds: f64 = args.get(1).map_or(Ok(10.0), |s| s.parse())?;
            let rate: f64 = args.get(2).map_or(Ok(500.0), |s| s.parse())?;
            let extra: Vec<String> = args.iter().skip(3).cloned().collect();
            rt.block_on(probe(seconds, rate, &extra))
        }
        _ => bail!(
            "usage: latency_probe relay [OUT_TOPIC] | probe SECONDS RATE [--py-relay] [--relay2] [--layout=L]"
        ),
    };
    rt.shutdown_timeout(Duration::from_millis(500));
    r
}

fn identity(name: &str) -> anyhow::Result<NodeIdentity> {
    let (ros, _) = RosArgs::parse::<&str>(&[])?;
    Ok(NodeIdentity::new(&ros, name))
}

/// The relay: see the module docs.
async fn relay(out_topic: &str) -> anyhow::Result<()> {
    init_logging(None);
    let name = match out_topic {
        "relay/command" => "latency_relay".to_owned(),
        other => format!(
            "latency_{}",
            other.replace(['/', '-'], "_").trim_end_matches("_command")
        ),
    };
    let id = identity(&name)?;
    let (_ctx, mut node) = open_node(&id, NodeOptions::new())?;
    let n = &mut node;
    let (_, obs) = subscription::<Observation>(
        n,
        &id,
        &[],
        "observation",
        qos::reliable(qos::OBSERVATION_DEPTH),
    )?;
    let (_, expert) = subscription::<Command>(
        n,
        &id,
        &[],
        "expert/command",
        qos::reliable(qos::COMMAND_DEPTH),
    )?;
    let (_, out) = publisher::<Command>(n, &id, &[], out_topic, qos::reliable(qos::COMMAND_DEPTH))?;
    let spinner = Spinner::start(&mut node)?;
    let relayed = relay_loop(&obs, &expert, &out).await;
    log::info!("relayed {relayed} commands");
    drop((obs, expert, out));
    spinner.stop(node).await;
    Ok(())
}

async fn relay_loop(
    obs: &ros2_client::Subscription<Observation>,
    expert: &ros2_client::Subscription<Command>,
    out: &Publisher<Command>,
) -> u64 {
    let obs_stream = obs.async_stream();
    tokio::pin!(obs_stream);
    let expert_stream = expert.async_stream();
    tokio::pin!(expert_stream);
    let ctrl_c = bagger::ros::shutdown_signal();
    tokio::pin!(ctrl_c);
    // The expert's latest command: the relay answers each observation at once with it (it
    // never waits, so it is the floor of one DDS hop; the arbiter also reads both inputs).
    let mut last_expert: Vec<f64> = vec![0.0; ACT_DIM];
    let mut relayed: u64 = 0;
    loop {
        tokio::select! {
            biased;
            _ = &mut ctrl_c => break,
            // As the arbiter: commands before observations.
            Some(r) = expert_stream.next() => {
                if let Ok((c, _)) = r {
                    last_expert = c.data;
                }
            }
            Some(r) = obs_stream.next() => {
                let Ok((o, _)) = r else { continue };
                let c = Command {
                    header: Header::now(&o.header.frame_id),
                    episode: o.episode,
                    step: o.step,
                    model_version: 0,
                    data: last_expert.clone(),
                };
                relayed += send(out, c);
            }
        }
    }
    relayed
}

fn send(out: &Publisher<Command>, c: Command) -> u64 {
    match out.publish(c) {
        Ok(()) => 1,
        Err(e) => {
            log::warn!("relay: {e:?}");
            0
        }
    }
}

/// A state on a smooth trajectory (the training episode's, cycled through later).
fn state(k: u32) -> Vec<f64> {
    let t = 0.08 * f64::from(k % TRAIN_STEPS);
    (0..OBS_DIM)
        .map(|i| 0.8 * (t + 0.9 * i as f64).sin())
        .collect()
}

/// A smooth expert the novice can learn: clip(tanh(W s)) with a fixed W.
fn expert_action(s: &[f64]) -> Vec<f64> {
    (0..ACT_DIM)
        .map(|j| {
            let z: f64 = s
                .iter()
                .enumerate()
                .map(|(i, x)| 0.4 * ((1 + i + 7 * j) as f64 * 1.7).sin() * x)
                .sum();
            z.tanh().clamp(-1.0, 1.0)
        })
        .collect()
}

fn obs_msg(e: u32, k: u32, data: Vec<f64>) -> Observation {
    Observation {
        header: Header::now("probe"),
        episode: e,
        step: k,
        data,
    }
}

fn cmd_msg(e: u32, k: u32, data: Vec<f64>) -> Command {
    Command {
        header: Header::now("probe"),
        episode: e,
        step: k,
        model_version: 0,
        data,
    }
}

fn episode_msg(kind: u8, e: u32, length: u32) -> EpisodeEvent {
    EpisodeEvent {
        header: Header::now("probe"),
        kind,
        episode: e,
        episode_return: 0.0,
        length,
    }
}

/// Latencies (ns since the run's base; 0: never) of one path, and its classes.
struct PathStats {
    name: String,
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
    late: usize,
    too_late: usize,
    lost: usize,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// Latency in ms of each step (None: lost).
fn latencies(sent: &[u64], rx: &[u64]) -> Vec<Option<f64>> {
    sent.iter()
        .zip(rx)
        .map(|(&s, &r)| (r > 0).then(|| r.saturating_sub(s) as f64 / 1e6))
        .collect()
}

fn stats(name: &str, lat: &[Option<f64>], late_ms: f64, period_ms: f64) -> PathStats {
    let mut v: Vec<f64> = lat.iter().flatten().copied().collect();
    v.sort_by(f64::total_cmp);
    PathStats {
        name: name.to_owned(),
        p50: percentile(&v, 0.5),
        p99: percentile(&v, 0.99),
        p999: percentile(&v, 0.999),
        max: v.last().copied().unwrap_or(f64::NAN),
        late: v.iter().filter(|&&x| x > late_ms && x <= period_ms).count(),
        too_late: v.iter().filter(|&&x| x > period_ms).count(),
        lost: lat.iter().filter(|x| x.is_none()).count(),
    }
}

/// Missed a deadline: later than one period, or lost.
fn missed(x: &Option<f64>, period_ms: f64) -> bool {
    x.is_none_or(|v| v > period_ms)
}

async fn probe(seconds: f64, rate: f64, extra: &[String]) -> anyhow::Result<()> {
    init_logging(None);
    let py_relay = extra.iter().any(|a| a == "--py-relay");
    let relay2 = extra.iter().any(|a| a == "--relay2");
    let layout = extra
        .iter()
        .find_map(|a| a.strip_prefix("--layout="))
        .unwrap_or("topic")
        .to_owned();
    let id = identity("latency_probe")?;
    let (_ctx, mut node) = open_node(&id, NodeOptions::new())?;
    let n = &mut node;
    let depth = 100;
    let (_, obs_pub) = publisher::<Observation>(n, &id, &[], "observation", qos::reliable(depth))?;
    let (_, exp_pub) = publisher::<Command>(n, &id, &[], "expert/command", qos::reliable(depth))?;
    let (_, ep_pub) = publisher::<EpisodeEvent>(n, &id, &[], "episode", qos::reliable(10))?;
    let (_, arb_sub) = subscription::<Command>(n, &id, &[], "command", qos::reliable(depth))?;
    let (_, relay_sub) =
        subscription::<Command>(n, &id, &[], "relay/command", qos::reliable(depth))?;
    let (_, py_sub) =
        subscription::<Command>(n, &id, &[], "relay_py/command", qos::reliable(depth))?;
    let (_, relay2_sub) =
        subscription::<Command>(n, &id, &[], "relay2/command", qos::reliable(depth))?;
    let (_, status_sub) =
        subscription::<ArbiterStatus>(n, &id, &[], "arbiter/status", qos::latched())?;
    let (_, diag_sub) =
        subscription::<DiagnosticArray>(n, &id, &[], "/diagnostics", qos::reliable(10))?;
    let spinner = Spinner::start(&mut node)?;

    // Everyone discovered and matched: the arbiter, the relay(s), the novice (topic layout).
    let want_obs_readers =
        2 + usize::from(layout == "topic") + usize::from(py_relay) + usize::from(relay2);
    let t0 = Instant::now();
    loop {
        let ok = node.subscription_count("/observation") >= want_obs_readers
            && node.publisher_count("/command") >= 1
            && node.publisher_count("/relay/command") >= 1
            && (!py_relay || node.publisher_count("/relay_py/command") >= 1)
            && (!relay2 || node.publisher_count("/relay2/command") >= 1);
        if ok {
            break;
        }
        if t0.elapsed() > Duration::from_secs(60) {
            bail!(
                "nodes not discovered in 60 s ({} readers of observation, {want_obs_readers} wanted)",
                node.subscription_count("/observation")
            );
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let status_stream = status_sub.async_stream();
    tokio::pin!(status_stream);
    // The arbiter announces its status once it matched our expert publisher.
    let mut status = tokio::time::timeout(Duration::from_secs(30), status_stream.next())
        .await
        .context("no arbiter/status in 30 s")?
        .context("status stream ended")?
        .map_err(|e| anyhow::anyhow!("status: {e:?}"))?
        .0;
    tokio::time::sleep(Duration::from_millis(500)).await;

    // Episode 0 trains a model (M = 32 dropout passes gate every step after).
    let train = |k: u32| {
        let s = state(k);
        (obs_msg(0, k, s.clone()), cmd_msg(0, k, expert_action(&s)))
    };
    publish(&ep_pub, episode_msg(EpisodeEvent::START, 0, 0))?;
    tokio::time::sleep(Duration::from_millis(50)).await;
    for k in 0..TRAIN_STEPS {
        let (o, c) = train(k);
        publish(&obs_pub, o)?;
        publish(&exp_pub, c)?;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    publish(&ep_pub, episode_msg(EpisodeEvent::END, 0, TRAIN_STEPS))?;
    let deadline = Instant::now() + Duration::from_secs(60);
    while status.model_version < 1 {
        let left = deadline.saturating_duration_since(Instant::now());
        status = tokio::time::timeout(left, status_stream.next())
            .await
            .context("no model in 60 s")?
            .context("status stream ended")?
            .map_err(|e| anyhow::anyhow!("status: {e:?}"))?
            .0;
    }
    // The novice node gets the policy (latched) and loads it.
    tokio::time::sleep(Duration::from_secs(1)).await;

    // The measured episode.
    let e = 1;
    let period = Duration::from_secs_f64(1.0 / rate);
    let steps = (seconds * rate).round() as usize;
    let states: Vec<(Vec<f64>, Vec<f64>)> = (0..TRAIN_STEPS)
        .map(|k| {
            let s = state(k);
            let a = expert_action(&s);
            (s, a)
        })
        .collect();
    publish(&ep_pub, episode_msg(EpisodeEvent::START, e, 0))?;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let base = Instant::now();
    // The base on the wall clock, to line the steps up with other processes' logs (the
    // RustDDS event-loop trace, BAGGER_DDS_LOOP_TRACE, prints CLOCK_REALTIME microseconds).
    let base_epoch_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros());
    println!("probe base: epoch_us={base_epoch_us}");
    // The sender: its own thread, sleeping to each tick (no busy wait: the machine has 2
    // cores); the latency counts from the actual publication, not the tick.
    let sender = std::thread::spawn(move || -> anyhow::Result<(Vec<u64>, Vec<u64>)> {
        let mut sent = vec![0u64; steps];
        // when the expert's command of each step was handed over (after the observation's)
        let mut sent_exp = vec![0u64; steps];
        let start = Instant::now() + Duration::from_millis(10);
        for (k, (slot, slot_exp)) in sent.iter_mut().zip(sent_exp.iter_mut()).enumerate() {
            let tick = start + period.mul_f64(k as f64);
            let now = Instant::now();
            if tick > now {
                std::thread::sleep(tick - now);
            }
            let (s, a) = &states[k % states.len()];
            let step = k as u32;
            let o = obs_msg(e, step, s.clone());
            let c = cmd_msg(e, step, a.clone());
            *slot = base.elapsed().as_nanos() as u64;
            publish(&obs_pub, o)?;
            publish(&exp_pub, c)?;
            *slot_exp = base.elapsed().as_nanos() as u64;
        }
        Ok((sent, sent_exp))
    });

    let mut arb_rx = vec![0u64; steps];
    let mut relay_rx = vec![0u64; steps];
    // When the probe's RustDDS event loop received each output (ns since the Unix epoch), for
    // BAGGER_PROBE_STEPS: splits a late step into its send path and the probe's own task.
    let mut arb_rx_dds = vec![0i64; steps];
    let mut relay_rx_dds = vec![0i64; steps];
    let mut py_rx = vec![0u64; steps];
    let mut relay2_rx = vec![0u64; steps];
    let mut last_diag: Option<DiagnosticArray> = None;
    // when each /diagnostics arrived (the arbiter publishes it once a second)
    let mut diag_rx: Vec<u64> = Vec::new();
    {
        let arb = arb_sub.async_stream();
        tokio::pin!(arb);
        let rel = relay_sub.async_stream();
        tokio::pin!(rel);
        let py = py_sub.async_stream();
        tokio::pin!(py);
        let rel2 = relay2_sub.async_stream();
        tokio::pin!(rel2);
        let diag = diag_sub.async_stream();
        tokio::pin!(diag);
        let run_end = base + period.mul_f64(steps as f64) + Duration::from_millis(10);
        // Drain 0.5 s, then wait for a /diagnostics sent after the last step.
        let drain_end = tokio::time::Instant::from_std(run_end + Duration::from_millis(500));
        let diag_after = run_end + Duration::from_millis(500);
        let hard_end = tokio::time::sleep_until(drain_end + Duration::from_secs(3));
        tokio::pin!(hard_end);
        let mut fresh_diag = false;
        let mark_dds = |rx: &mut [i64], c: &Command, i: &ros2_client::MessageInfo| {
            let k = c.step as usize;
            if c.episode == e && k < rx.len() && rx[k] == 0 {
                rx[k] = i.received_timestamp().map_or(0, |t| t.to_nanos());
            }
        };
        let mark = |rx: &mut [u64], c: &Command| {
            let k = c.step as usize;
            if c.episode == e && k < rx.len() && rx[k] == 0 {
                rx[k] = base.elapsed().as_nanos() as u64;
            }
        };
        loop {
            if fresh_diag && Instant::now() >= diag_after {
                break;
            }
            tokio::select! {
                biased;
                Some(Ok((c, i))) = arb.next() => {
                    mark(&mut arb_rx, &c);
                    mark_dds(&mut arb_rx_dds, &c, &i);
                }
                Some(Ok((c, i))) = rel.next() => {
                    mark(&mut relay_rx, &c);
                    mark_dds(&mut relay_rx_dds, &c, &i);
                }
                Some(Ok((c, _))) = py.next() => mark(&mut py_rx, &c),
                Some(Ok((c, _))) = rel2.next() => mark(&mut relay2_rx, &c),
                Some(Ok((d, _))) = diag.next() => {
                    diag_rx.push(base.elapsed().as_nanos() as u64);
                    if Instant::now() >= diag_after {
                        fresh_diag = true;
                    }
                    last_diag = Some(d);
                }
                _ = &mut hard_end => break,
            }
        }
    }
    let (sent, sent_exp) = sender
        .join()
        .map_err(|_| anyhow::anyhow!("the sender thread panicked"))??;
    let achieved = steps as f64
        / (Duration::from_nanos(sent[steps - 1].saturating_sub(sent[0])).as_secs_f64()
            + period.as_secs_f64());

    let period_ms = period.as_secs_f64() * 1e3;
    let late_ms = (0.2 * period_ms).min(5.0);
    let relay_lat = latencies(&sent, &relay_rx);
    let arb_lat = latencies(&sent, &arb_rx);
    // Every step's send time and both latencies, for benches/latency/trace_match.py.
    if let Ok(path) = std::env::var("BAGGER_PROBE_STEPS") {
        let mut csv =
            String::from("step,sent_ms,arbiter_ms,relay_ms,arbiter_dds_rx_ns,relay_dds_rx_ns\n");
        let f = |x: &Option<f64>| x.map_or(String::new(), |v| format!("{v:.3}"));
        for k in 0..steps {
            csv.push_str(&format!(
                "{k},{:.3},{},{},{},{}\n",
                sent[k] as f64 / 1e6,
                f(&arb_lat[k]),
                f(&relay_lat[k]),
                arb_rx_dds[k],
                relay_rx_dds[k]
            ));
        }
        if let Err(e) = std::fs::write(&path, csv) {
            eprintln!("BAGGER_PROBE_STEPS: writing {path}: {e}");
        }
    }
    let mut rows = vec![
        stats("Rust relay (no work)", &relay_lat, late_ms, period_ms),
        stats(
            &format!("bagger arbiter ({layout})"),
            &arb_lat,
            late_ms,
            period_ms,
        ),
    ];
    let relay2_lat = latencies(&sent, &relay2_rx);
    if relay2 {
        rows.push(stats(
            "Rust relay 2 (control)",
            &relay2_lat,
            late_ms,
            period_ms,
        ));
    }
    if py_relay {
        rows.push(stats(
            "rclpy relay",
            &latencies(&sent, &py_rx),
            late_ms,
            period_ms,
        ));
    }
    println!(
        "\n{steps} steps at {rate:.0} Hz ({seconds:.0} s; sent at {achieved:.1} Hz); late > {late_ms:.3} ms, too late > {period_ms:.3} ms (one period)"
    );
    println!(
        "{:<28}{:>9}{:>9}{:>9}{:>9}{:>7}{:>9}{:>6}",
        "path", "p50 ms", "p99 ms", "p99.9 ms", "max ms", "late", "too late", "lost"
    );
    for r in &rows {
        println!(
            "{:<28}{:>9.3}{:>9.3}{:>9.3}{:>9.3}{:>7}{:>9}{:>6}",
            r.name, r.p50, r.p99, r.p999, r.max, r.late, r.too_late, r.lost
        );
    }
    for (name, lat) in [("relay", &relay_lat), ("arbiter", &arb_lat)] {
        let lost: Vec<usize> = (0..lat.len()).filter(|&k| lat[k].is_none()).collect();
        if let (Some(first), Some(last)) = (lost.first(), lost.last()) {
            println!("{name}: {} lost, steps {first}..={last}", lost.len());
        }
    }
    let only_arb = arb_lat
        .iter()
        .zip(&relay_lat)
        .filter(|(a, r)| missed(a, period_ms) && !missed(r, period_ms))
        .count();
    let only_relay = arb_lat
        .iter()
        .zip(&relay_lat)
        .filter(|(a, r)| !missed(a, period_ms) && missed(r, period_ms))
        .count();
    println!(
        "deadlines (one period) missed by the arbiter and not by the relay: {only_arb}; by the relay and not by the arbiter: {only_relay}"
    );
    if relay2 {
        // The control: two identical relays, one-sided misses between them (the floor of the
        // count above on this machine, in this run), and the arbiter against the second relay.
        let one_sided = |a: &[Option<f64>], b: &[Option<f64>]| {
            a.iter()
                .zip(b)
                .filter(|(x, y)| missed(x, period_ms) && !missed(y, period_ms))
                .count()
        };
        println!(
            "control: missed by relay 2 and not by the relay: {}; by the relay and not by relay 2: {}; by the arbiter and not by relay 2: {}; by the arbiter and by neither relay: {}",
            one_sided(&relay2_lat, &relay_lat),
            one_sided(&relay_lat, &relay2_lat),
            one_sided(&arb_lat, &relay2_lat),
            (0..steps)
                .filter(|&k| missed(&arb_lat[k], period_ms)
                    && !missed(&relay_lat[k], period_ms)
                    && !missed(&relay2_lat[k], period_ms))
                .count()
        );
    }
    // On those steps: how late the relay was (a shared stall puts it near the period too).
    let mut near: Vec<f64> = arb_lat
        .iter()
        .zip(&relay_lat)
        .filter(|(a, r)| missed(a, period_ms) && !missed(r, period_ms))
        .filter_map(|(_, r)| *r)
        .collect();
    near.sort_by(f64::total_cmp);
    if !near.is_empty() {
        println!(
            "  the relay on those steps: min {:.3} ms, median {:.3} ms (period {period_ms:.3} ms)",
            near[0],
            percentile(&near, 0.5)
        );
    }
    // Each step missed by one path only, with timestamps (ms since the run's base): when it
    // was sent, how long the expert's command took to hand over after the observation, both
    // paths' latencies, the steps around it, and the nearest /diagnostics arrival.
    let ms = |ns: u64| ns as f64 / 1e6;
    let fmt = |x: &Option<f64>| x.map_or("lost".to_owned(), |v| format!("{v:.3}"));
    // Where each step missed by the arbiter only comes from: a stall the relay shared (the
    // relay slower than half a period on that step or within two steps of it; at 500 Hz
    // 10-30 % of the relay's steps are "late", > 0.4 ms, so that is no sign), the probe's own sender
    // (the expert's command handed over > late_ms after the observation: the arbiter waits
    // for it, the relay does not), or neither (the arbiter's process on its own).
    let late_at = |k: usize| relay_lat[k].is_none_or(|v| v > 0.5 * period_ms);
    let (mut shared, mut probe_late, mut own) = (0, 0, 0);
    for k in
        (0..steps).filter(|&k| missed(&arb_lat[k], period_ms) && !missed(&relay_lat[k], period_ms))
    {
        if (k.saturating_sub(2)..(k + 3).min(steps)).any(late_at) {
            shared += 1;
        } else if ms(sent_exp[k].saturating_sub(sent[k])) > late_ms {
            probe_late += 1;
        } else {
            own += 1;
        }
    }
    println!(
        "missed by the arbiter only, by cause: shared stall (relay > half a period within 2 steps) {shared}, probe's expert command late {probe_late}, the arbiter alone {own}"
    );
    for (who, mine, other) in [
        ("arbiter", &arb_lat, &relay_lat),
        ("relay", &relay_lat, &arb_lat),
    ] {
        let ks: Vec<usize> = (0..steps)
            .filter(|&k| missed(&mine[k], period_ms) && !missed(&other[k], period_ms))
            .collect();
        for &k in ks.iter().take(40) {
            let t = sent[k];
            let near_diag = diag_rx
                .iter()
                .map(|&d| d as f64 / 1e6 - ms(t))
                .min_by(|a, b| a.abs().total_cmp(&b.abs()))
                .unwrap_or(f64::NAN);
            let around = |lat: &[Option<f64>]| {
                (k.saturating_sub(2)..(k + 3).min(steps))
                    .map(|j| fmt(&lat[j]))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            println!(
                "missed by the {who} only: step {k} sent at {:.3} ms (expert's command {:.3} ms after the observation); arbiter {} ms, relay {} ms; steps k-2..k+2 arbiter [{}] relay [{}]; nearest /diagnostics {:+.1} ms",
                ms(t),
                ms(sent_exp[k].saturating_sub(t)),
                fmt(&arb_lat[k]),
                fmt(&relay_lat[k]),
                around(&arb_lat),
                around(&relay_lat),
                near_diag
            );
        }
    }
    match last_diag
        .as_ref()
        .and_then(|d| d.status.iter().find(|s| s.name.ends_with(": arbitration")))
    {
        Some(s) => {
            let v = |k: &str| {
                s.values
                    .iter()
                    .find(|kv| kv.key == k)
                    .map_or("?".to_owned(), |kv| kv.value.clone())
            };
            // Counted over the node's life: the training episode's 60 expert steps included.
            println!(
                "arbiter steps (/diagnostics, all episodes): novice {} expert {} fallback {}",
                v("novice_steps"),
                v("expert_steps"),
                v("fallback_steps")
            );
            println!(
                "arbiter step time (its own, /diagnostics, observation received -> command handed to DDS, all {} steps): p50 {} us p99 {} us p99.9 {} us max {} us",
                v("step_time_count"),
                v("step_time_p50_us"),
                v("step_time_p99_us"),
                v("step_time_p999_us"),
                v("step_time_max_us")
            );
            println!(
                "arbiter work per step (its last input or deadline -> command handed to DDS): p50 {} us p99 {} us p99.9 {} us max {} us",
                v("step_work_p50_us"),
                v("step_work_p99_us"),
                v("step_work_p999_us"),
                v("step_work_max_us")
            );
        }
        None => println!("arbiter step time: no /diagnostics received"),
    }
    let (r, a) = (&rows[0], &rows[1]);
    println!(
        "summary: rate_hz={rate:.0} relay_p50_ms={:.3} relay_p99_ms={:.3} arbiter_p50_ms={:.3} arbiter_p99_ms={:.3} p99_diff_ms={:.3} relay_late={} arbiter_late={}",
        r.p50,
        r.p99,
        a.p50,
        a.p99,
        a.p99 - r.p99,
        r.late + r.too_late + r.lost,
        a.late + a.too_late + a.lost
    );
    drop((arb_sub, relay_sub, py_sub, relay2_sub, diag_sub, ep_pub));
    spinner.stop(node).await;
    Ok(())
}

fn publish<M: serde::Serialize + std::fmt::Debug>(p: &Publisher<M>, m: M) -> anyhow::Result<()> {
    p.publish(m).map_err(|e| anyhow::anyhow!("publish: {e:?}"))
}
