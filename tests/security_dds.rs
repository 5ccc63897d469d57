//! DDS Security through real RustDDS (issue 11): a keystore made by `bagger::security` is
//! accepted (two secure participants exchange Commands on `expert/command`), a participant
//! with a certificate but no permission to publish `expert/command` is refused, an unsecured
//! participant reaches nothing, and Enforce without a keystore refuses to start (the library
//! and the `bagger arbiter` binary).
//!
//! DDS must not see the machine's interfaces: the test re-runs itself inside
//! launch_scripts/isolated.sh (a fresh network namespace with only loopback).

use std::path::Path;
use std::process::Command as Proc;
use std::time::{Duration, Instant};

use bagger::msgs::Command;
use bagger::ros::args::NodeIdentity;
use bagger::ros::{open_node, publisher, qos, subscription};
use bagger::security::keystore::{create_enclave, create_keystore};
use bagger::security::policy::Policy;
use ros2_client::NodeOptions;

const INNER: &str = "BAGGER_SECURITY_TEST_INNER";

fn id(name: &str, enclave: &str) -> NodeIdentity {
    NodeIdentity {
        namespace: "/".into(),
        name: name.into(),
        enclave: Some(enclave.into()),
    }
}

fn cmd(step: u32) -> Command {
    Command {
        step,
        data: vec![0.5, -0.5],
        ..Command::default()
    }
}

#[test]
fn secure_peers_in_a_network_namespace() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if std::env::var_os(INNER).is_none() {
        let me = std::env::current_exe().unwrap();
        let status = Proc::new(root.join("launch_scripts/isolated.sh"))
            .arg(&me)
            .args([
                "--exact",
                "secure_peers_in_a_network_namespace",
                "--nocapture",
            ])
            .env(INNER, "1")
            .status()
            .expect("running launch_scripts/isolated.sh");
        assert!(status.success(), "the isolated run failed");
        return;
    }
    std::env::set_var("ROS_DISTRO", "jazzy");
    let _ = env_logger::builder().is_test(true).try_init();
    let tmp = tempfile::tempdir().unwrap();
    let ks = tmp.path().join("keystore");
    let policy = Policy::parse(
        "domains: [0]
common: {publish: [/rosout, /parameter_events], subscribe: [/parameter_events, /clock]}
enclaves:
  /arb: {subscribe: [expert/command]}
  /expert: {publish: [expert/command]}
  /rogue: {publish: [observation], subscribe: [expert/command]}
",
    )
    .unwrap();
    create_keystore(&ks, &policy).unwrap();
    for e in ["/arb", "/expert", "/rogue"] {
        create_enclave(&ks, e, &policy).unwrap();
    }
    // The shipped policy's enclaves are all made too.
    let shipped = Policy::load(&root.join("config/security_policy.yaml")).unwrap();
    let ks2 = tmp.path().join("shipped");
    create_keystore(&ks2, &shipped).unwrap();
    for e in shipped.enclaves.keys() {
        create_enclave(&ks2, e, &shipped).unwrap();
    }

    std::env::set_var("ROS_SECURITY_ENABLE", "true");
    std::env::set_var("ROS_SECURITY_STRATEGY", "Enforce");
    std::env::set_var("ROS_SECURITY_KEYSTORE", &ks);

    // Enforce: an enclave that is not in the keystore stops the node before DDS.
    let e = open_node(&id("nobody", "/nobody"), NodeOptions::new())
        .err()
        .expect("Enforce with a missing enclave must fail")
        .to_string();
    assert!(e.contains("refusing to start"), "{e}");

    let (_ctx_a, mut arb) = open_node(&id("arb", "/arb"), NodeOptions::new()).unwrap();
    let (_, sub) = subscription::<Command>(
        &mut arb,
        &id("arb", "/arb"),
        &[],
        "expert/command",
        qos::reliable(100),
    )
    .unwrap();
    let (_ctx_e, mut exp) = open_node(&id("expert", "/expert"), NodeOptions::new()).unwrap();
    let (_, expert_pub) = publisher::<Command>(
        &mut exp,
        &id("expert", "/expert"),
        &[],
        "expert/command",
        qos::reliable(100),
    )
    .unwrap();

    // A certificate from the same CA, but no permission to publish expert/command.
    let (_ctx_r, mut rogue) = open_node(&id("rogue", "/rogue"), NodeOptions::new()).unwrap();
    let rogue_pub = publisher::<Command>(
        &mut rogue,
        &id("rogue", "/rogue"),
        &[],
        "expert/command",
        qos::reliable(100),
    );
    eprintln!(
        "rogue publisher: {}",
        match &rogue_pub {
            Err(e) => format!("refused: {e}"),
            Ok(_) => "created (the remote side must refuse it)".into(),
        }
    );

    // An unsecured participant on the same domain.
    let plain_ctx = ros2_client::Context::with_options(ros2_client::ContextOptions::new()).unwrap();
    let mut plain = plain_ctx
        .new_node(
            ros2_client::NodeName::new("/", "plain").unwrap(),
            NodeOptions::new(),
        )
        .unwrap();
    let (_, plain_pub) = publisher::<Command>(
        &mut plain,
        &id("plain", "/"),
        &[],
        "expert/command",
        qos::reliable(100),
    )
    .unwrap();

    // Expert steps 0..; rogue and plain publish steps 1000.. and 2000...
    let t0 = Instant::now();
    let mut got_expert = 0;
    let mut got_other = 0;
    let mut step = 0;
    while t0.elapsed() < Duration::from_secs(25)
        && (got_expert < 20 || t0.elapsed() < Duration::from_secs(8))
    {
        expert_pub.publish(cmd(step)).unwrap();
        if let Ok(p) = &rogue_pub {
            let _ = p.1.publish(cmd(1000 + step));
        }
        let _ = plain_pub.publish(cmd(2000 + step));
        step += 1;
        std::thread::sleep(Duration::from_millis(50));
        while let Ok(Some((c, _))) = sub.take() {
            if c.step < 1000 {
                got_expert += 1;
            } else {
                got_other += 1;
            }
        }
    }
    eprintln!(
        "secure: {got_expert} of {step} expert commands received, {got_other} from the rogue or the plain participant"
    );
    assert!(
        got_expert >= 20,
        "the secure peers did not talk: {got_expert}"
    );
    assert_eq!(
        got_other, 0,
        "an unpermitted or unsecured publisher got through"
    );

    mixed_graph(tmp.path());

    // The binary: Enforce with no keystore exits non-zero, saying why.
    let out = Proc::new(env!("CARGO_BIN_EXE_bagger"))
        .args(["arbiter", "--ros-args", "--params-file"])
        .arg(root.join("config/reacher.yaml"))
        .args(["-p", "startup_wait_ms:=0", "--enclave", "/bagger_arbiter"])
        .env("ROS_SECURITY_KEYSTORE", tmp.path().join("no-such-keystore"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "started: {stderr}");
    assert!(stderr.contains("refusing to start unsecured"), "{stderr}");
}

/// Counts the samples `sub` takes per step range (step / 1000) while `publish(step)` runs.
fn exchange(
    sub: &ros2_client::Subscription<Command>,
    mut publish: impl FnMut(u32),
    wanted: usize,
) -> [usize; 4] {
    let t0 = Instant::now();
    let mut got = [0usize; 4];
    let mut step = 0;
    while t0.elapsed() < Duration::from_secs(25)
        && (got[0] < wanted || t0.elapsed() < Duration::from_secs(8))
    {
        publish(step);
        step += 1;
        std::thread::sleep(Duration::from_millis(50));
        while let Ok(Some((c, _))) = sub.take() {
            got[(c.step / 1000).min(3) as usize] += 1;
        }
    }
    got
}

/// The governance of config/security_policy_mixed.yaml's kind: a participant without DDS
/// Security never reaches a protected topic, while the secure peers still talk on it.
fn mixed_graph(tmp: &Path) {
    let ks = tmp.join("mixed");
    let policy = Policy::parse(
        "open_topics: [observation]
common: {publish: [/rosout, /parameter_events], subscribe: [/parameter_events, /clock]}
enclaves:
  /arb: {subscribe: [observation, novice/command]}
  /novice: {publish: [novice/command]}
",
    )
    .unwrap();
    create_keystore(&ks, &policy).unwrap();
    for e in ["/arb", "/novice"] {
        create_enclave(&ks, e, &policy).unwrap();
    }
    std::env::set_var("ROS_SECURITY_KEYSTORE", &ks);
    let (_ca, mut arb) = open_node(&id("arb2", "/arb"), NodeOptions::new()).unwrap();
    let arb_id = id("arb2", "/arb");
    let (_, obs_sub) =
        subscription::<Command>(&mut arb, &arb_id, &[], "observation", qos::reliable(100)).unwrap();
    let (_, nov_sub) =
        subscription::<Command>(&mut arb, &arb_id, &[], "novice/command", qos::reliable(100))
            .unwrap();
    let (_cn, mut nov) = open_node(&id("novice", "/novice"), NodeOptions::new()).unwrap();
    let (_, nov_pub) = publisher::<Command>(
        &mut nov,
        &id("novice", "/novice"),
        &[],
        "novice/command",
        qos::reliable(100),
    )
    .unwrap();
    let plain_ctx = ros2_client::Context::with_options(ros2_client::ContextOptions::new()).unwrap();
    let mut plain = plain_ctx
        .new_node(
            ros2_client::NodeName::new("/", "plain2").unwrap(),
            NodeOptions::new(),
        )
        .unwrap();
    let pid = id("plain2", "/");
    let (_, plain_obs) =
        publisher::<Command>(&mut plain, &pid, &[], "observation", qos::reliable(100)).unwrap();
    let (_, plain_nov) =
        publisher::<Command>(&mut plain, &pid, &[], "novice/command", qos::reliable(100)).unwrap();
    let got_obs = exchange(&obs_sub, |k| plain_obs.publish(cmd(k)).unwrap(), 20);
    let got_nov = exchange(
        &nov_sub,
        |k| {
            nov_pub.publish(cmd(k)).unwrap();
            plain_nov.publish(cmd(1000 + k)).unwrap();
        },
        20,
    );
    eprintln!(
        "mixed: open topic from the unsecured participant {got_obs:?}; protected topic: secure novice {}, unsecured {}",
        got_nov[0], got_nov[1]
    );
    // Known limit (README "Security"): rustdds 0.15 delivers nothing from the unauthenticated
    // writer even on the open topic (0 samples measured), so this is printed, not asserted;
    // when it starts to arrive, demo.sh --secure can turn DDS Security on.
    assert!(
        got_nov[0] >= 20,
        "the secure novice did not reach: {got_nov:?}"
    );
    assert_eq!(
        got_nov[1], 0,
        "an unsecured publisher reached a protected topic"
    );
}
