//! What the tests' ArbiterNode handed out: one `Outputs` that keeps every output, shared by
//! the DDS-free node tests (each test file uses the fields it checks).
#![allow(dead_code)]

use bagger::msgs::{
    ArbiterStatus, Command, Decision, DiagnosticArray, ExpertRequest, Handover, PolicyUpdate,
};
use bagger::ros::arbiter_node::{Outputs, TrainJob};

/// What the node handed out, in order.
#[derive(Default)]
pub struct Captured {
    pub commands: Vec<Command>,
    pub decisions: Vec<Decision>,
    pub statuses: Vec<ArbiterStatus>,
    pub policies: Vec<PolicyUpdate>,
    pub diagnostics: Vec<DiagnosticArray>,
    pub jobs: Vec<TrainJob>,
    pub requests: Vec<ExpertRequest>,
    pub handovers: Vec<Handover>,
    /// Command and decision (episode, step, kind) in the order they were handed out.
    pub order: Vec<(u32, u32, &'static str)>,
}

impl Outputs for Captured {
    fn command(&mut self, c: Command) {
        self.order.push((c.episode, c.step, "command"));
        self.commands.push(c);
    }
    fn decision(&mut self, d: Decision) {
        self.order.push((d.episode, d.step, "decision"));
        self.decisions.push(d);
    }
    fn status(&mut self, s: ArbiterStatus) {
        self.statuses.push(s);
    }
    fn policy(&mut self, p: PolicyUpdate) {
        self.policies.push(p);
    }
    fn diagnostics(&mut self, d: DiagnosticArray) {
        self.diagnostics.push(d);
    }
    fn train(&mut self, job: TrainJob) {
        self.jobs.push(job);
    }
    fn expert_request(&mut self, r: ExpertRequest) {
        self.requests.push(r);
    }
    fn handover(&mut self, h: Handover) {
        self.handovers.push(h);
    }
}
