//! A small multilayer perceptron on nalgebra: ReLU hidden layers, linear output, inverted
//! dropout after every hidden layer, L2 weight decay, minibatches, a validation split with
//! early stopping, and input / output standardisation stored with the weights.
//!
//! [`Mlp::fit`] in steps: check the data, split off the validation samples, fit the
//! standardisers, then epochs of minibatch steps (dropout masks, forward, backward, one
//! [`Adam`] step) with early stopping on the validation loss. The standardiser is
//! [`Standardizer`] (in [`crate::core::standardize`]), the optimiser [`crate::core::adam`].
//!
//! Layout: a batch is a matrix with one sample per column (`features x batch`), weights are
//! `out x in`. Training is single-threaded and seeded, so it is bit-for-bit reproducible.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use super::dense;
use super::rng::{self, CoreRng};
pub use super::standardize::Standardizer;

/// Errors of network construction and training.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NnError {
    #[error("invalid network spec: {0}")]
    Spec(String),
    #[error("invalid training config: {0}")]
    Config(String),
    #[error("data shape mismatch: {0}")]
    Shape(String),
    #[error("no training data")]
    Empty,
    #[error("non-finite value in training data")]
    NonFinite,
    #[error("training diverged (non-finite loss)")]
    Diverged,
}

/// Architecture of an [`Mlp`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpSpec {
    pub input: usize,
    pub hidden: Vec<usize>,
    pub output: usize,
    /// Dropout probability after each hidden layer (0 disables it).
    pub dropout: f64,
}

impl MlpSpec {
    pub fn new(input: usize, hidden: &[usize], output: usize, dropout: f64) -> Self {
        MlpSpec {
            input,
            hidden: hidden.to_vec(),
            output,
            dropout,
        }
    }

    /// Layer widths from input to output.
    pub fn widths(&self) -> Vec<usize> {
        let mut w = Vec::with_capacity(self.hidden.len() + 2);
        w.push(self.input);
        w.extend_from_slice(&self.hidden);
        w.push(self.output);
        w
    }

    pub fn check(&self) -> Result<(), NnError> {
        if self.input == 0 || self.output == 0 || self.hidden.contains(&0) {
            return Err(NnError::Spec(format!("zero width in {:?}", self.widths())));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(NnError::Spec(format!(
                "dropout {} not in [0, 1)",
                self.dropout
            )));
        }
        Ok(())
    }
}

/// The training loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    /// Mean squared error on standardised targets.
    Mse,
    /// Binary cross-entropy on the logit (one output, targets 0 / 1, no output scaling).
    Logistic,
}

/// Training hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Coefficient of `sum ||W||^2` added to the loss (weights, not biases).
    pub l2: f64,
    /// Fraction of samples held out for early stopping (none if that leaves < 1 sample).
    pub val_fraction: f64,
    /// Stop after this many epochs without a better validation loss (0: never stop early).
    pub patience: usize,
    /// At least this many optimiser steps: on a small data set (few minibatches per epoch)
    /// the epoch budget (and the patience) is stretched to reach it.
    pub min_steps: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 100,
            batch_size: 64,
            learning_rate: 3e-3,
            l2: 1e-4,
            val_fraction: 0.1,
            patience: 10,
            min_steps: 1000,
        }
    }
}

impl TrainConfig {
    /// The epoch budget and the patience for `batches` minibatches per epoch, both stretched
    /// by the same factor so that training takes at least `min_steps` steps.
    fn epoch_budget(&self, batches: usize) -> (usize, usize) {
        let stretch = self.min_steps.div_ceil(batches.max(1) * self.epochs).max(1);
        (self.epochs * stretch, self.patience * stretch)
    }

    pub fn check(&self) -> Result<(), NnError> {
        if self.epochs == 0 || self.batch_size == 0 {
            return Err(NnError::Config(
                "epochs and batch_size must be positive".into(),
            ));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(NnError::Config(format!(
                "learning_rate {}",
                self.learning_rate
            )));
        }
        if !(self.l2 >= 0.0 && self.l2.is_finite()) {
            return Err(NnError::Config(format!("l2 {}", self.l2)));
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return Err(NnError::Config(format!(
                "val_fraction {}",
                self.val_fraction
            )));
        }
        Ok(())
    }
}

/// What [`Mlp::fit`] did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    pub epochs_run: usize,
    pub best_epoch: usize,
    /// Mean training loss (data term, standardised units) of the last epoch.
    pub train_loss: f64,
    /// Best validation loss (data term, standardised units); NaN without a validation split.
    pub val_loss: f64,
    /// Indices (into the data given to `fit`) of the validation samples.
    pub val_indices: Vec<usize>,
}

/// A stored standardiser fits a `dim`-wide layer and has finite values, positive scales.
fn check_norm(norm: &Standardizer, dim: usize) -> Result<(), NnError> {
    if norm.mean.len() != dim || norm.scale.len() != dim {
        return Err(NnError::Shape(format!(
            "standardiser of dim {} for {dim}",
            norm.mean.len()
        )));
    }
    if !norm.mean.iter().chain(&norm.scale).all(|v| v.is_finite())
        || norm.scale.iter().any(|s| *s <= 0.0)
    {
        return Err(NnError::Spec(
            "standardiser has non-finite or non-positive values".into(),
        ));
    }
    Ok(())
}

/// Gradients of the loss with respect to each layer's weights and biases.
#[derive(Debug, Clone)]
pub struct Grads {
    pub weights: Vec<DMatrix<f64>>,
    pub biases: Vec<DVector<f64>>,
}

/// A multilayer perceptron with its standardisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    spec: MlpSpec,
    loss: Loss,
    weights: Vec<DMatrix<f64>>,
    biases: Vec<DVector<f64>>,
    x_norm: Standardizer,
    y_norm: Standardizer,
}

struct Workspace {
    batch: usize,
    /// Layer inputs: a[0] is the standardised input, a[l] the (masked) activation of layer l-1.
    a: Vec<DMatrix<f64>>,
    /// Pre-activations of every layer.
    z: Vec<DMatrix<f64>>,
    /// Dropout masks (0 or 1/(1-p)) of the hidden layers.
    mask: Vec<DMatrix<f64>>,
    delta: Vec<DMatrix<f64>>,
    /// Scratch of the backward pass: a layer's weights transposed (`in x out`), for
    /// [`dense::gemm`].
    wt: Vec<f64>,
}

impl Workspace {
    fn new(widths: &[usize], batch: usize) -> Self {
        let l = widths.len() - 1;
        let wmax = (0..l).map(|i| widths[i] * widths[i + 1]).max().unwrap_or(0);
        Workspace {
            wt: vec![0.0; wmax],
            batch,
            a: (0..l).map(|i| DMatrix::zeros(widths[i], batch)).collect(),
            z: (0..l)
                .map(|i| DMatrix::zeros(widths[i + 1], batch))
                .collect(),
            mask: (0..l.saturating_sub(1))
                .map(|i| DMatrix::zeros(widths[i + 1], batch))
                .collect(),
            delta: (0..l)
                .map(|i| DMatrix::zeros(widths[i + 1], batch))
                .collect(),
        }
    }
}

impl Mlp {
    /// A freshly initialised network (He-normal weights, zero biases) with identity
    /// standardisation.
    pub fn new(spec: MlpSpec, loss: Loss, seed: u64) -> Result<Self, NnError> {
        spec.check()?;
        if loss == Loss::Logistic && spec.output != 1 {
            return Err(NnError::Spec(
                "logistic loss needs exactly one output".into(),
            ));
        }
        let widths = spec.widths();
        let mut r = rng::rng_from_key(rng::derive(seed, 0x1417));
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for l in 0..widths.len() - 1 {
            let std = (2.0 / widths[l] as f64).sqrt();
            weights.push(DMatrix::from_fn(widths[l + 1], widths[l], |_, _| {
                std * rng::normal(&mut r)
            }));
            biases.push(DVector::zeros(widths[l + 1]));
        }
        Ok(Mlp {
            x_norm: Standardizer::identity(spec.input),
            y_norm: Standardizer::identity(spec.output),
            spec,
            loss,
            weights,
            biases,
        })
    }

    /// Rebuilds a network from stored parts (checks every shape and value).
    pub fn from_parts(
        spec: MlpSpec,
        loss: Loss,
        weights: Vec<DMatrix<f64>>,
        biases: Vec<DVector<f64>>,
        x_norm: Standardizer,
        y_norm: Standardizer,
    ) -> Result<Self, NnError> {
        spec.check()?;
        let widths = spec.widths();
        if weights.len() != widths.len() - 1 || biases.len() != weights.len() {
            return Err(NnError::Shape(format!(
                "{} layers for widths {widths:?}",
                weights.len()
            )));
        }
        for l in 0..weights.len() {
            if weights[l].shape() != (widths[l + 1], widths[l]) || biases[l].len() != widths[l + 1]
            {
                return Err(NnError::Shape(format!(
                    "layer {l} shape {:?}",
                    weights[l].shape()
                )));
            }
            if !weights[l]
                .iter()
                .chain(biases[l].iter())
                .all(|v| v.is_finite())
            {
                return Err(NnError::NonFinite);
            }
        }
        check_norm(&x_norm, spec.input)?;
        check_norm(&y_norm, spec.output)?;
        Ok(Mlp {
            spec,
            loss,
            weights,
            biases,
            x_norm,
            y_norm,
        })
    }

    pub fn spec(&self) -> &MlpSpec {
        &self.spec
    }
    pub fn loss(&self) -> Loss {
        self.loss
    }
    pub fn weights(&self) -> &[DMatrix<f64>] {
        &self.weights
    }
    pub fn biases(&self) -> &[DVector<f64>] {
        &self.biases
    }
    pub fn x_norm(&self) -> &Standardizer {
        &self.x_norm
    }
    pub fn y_norm(&self) -> &Standardizer {
        &self.y_norm
    }
    pub fn input_dim(&self) -> usize {
        self.spec.input
    }
    pub fn output_dim(&self) -> usize {
        self.spec.output
    }
    pub fn num_layers(&self) -> usize {
        self.weights.len()
    }
    /// Number of trainable parameters.
    pub fn num_params(&self) -> usize {
        self.weights.iter().map(|w| w.len()).sum::<usize>()
            + self.biases.iter().map(|b| b.len()).sum::<usize>()
    }

    /// Deterministic forward pass (dropout off) of one sample, in data units. For a logistic
    /// network the output is the logit.
    pub fn forward(&self, x: &[f64]) -> Vec<f64> {
        let xs = DMatrix::from_column_slice(self.spec.input, 1, x);
        let y = self.predict_batch(&xs);
        y.as_slice().to_vec()
    }

    /// Deterministic forward pass of a batch (`input x n`), in data units (`output x n`).
    pub fn predict_batch(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let mut z = self.predict_std(&self.x_norm.apply_matrix(x));
        if self.loss == Loss::Mse {
            for mut c in z.column_iter_mut() {
                for i in 0..self.spec.output {
                    c[i] = c[i] * self.y_norm.scale[i] + self.y_norm.mean[i];
                }
            }
        }
        z
    }

    /// Forward pass in standardised units, dropout off.
    pub fn predict_std(&self, xs: &DMatrix<f64>) -> DMatrix<f64> {
        let n = xs.ncols();
        let mut a = xs.clone();
        let last = self.weights.len() - 1;
        for l in 0..=last {
            let mut z = DMatrix::zeros(self.weights[l].nrows(), n);
            z.gemm(1.0, &self.weights[l], &a, 0.0);
            for mut c in z.column_iter_mut() {
                c += &self.biases[l];
            }
            if l < last {
                z.apply(|v| *v = v.max(0.0));
            }
            a = z;
        }
        a
    }

    /// The data term of the loss for standardised outputs `out` and targets `y`, and (if
    /// `grad` is given) its gradient with respect to `out`.
    fn data_loss(
        &self,
        out: &DMatrix<f64>,
        y: &DMatrix<f64>,
        grad: Option<&mut DMatrix<f64>>,
    ) -> f64 {
        let b = out.ncols() as f64;
        match self.loss {
            Loss::Mse => {
                let denom = b * out.nrows() as f64;
                let mut s = 0.0;
                match grad {
                    Some(g) => {
                        let (g, out, y) = (g.as_mut_slice(), out.as_slice(), y.as_slice());
                        for ((gi, o), t) in g.iter_mut().zip(out).zip(y) {
                            let d = o - t;
                            s += d * d;
                            *gi = 2.0 * d / denom;
                        }
                    }
                    None => {
                        for (o, t) in out.as_slice().iter().zip(y.as_slice()) {
                            s += (o - t) * (o - t);
                        }
                    }
                }
                s / denom
            }
            Loss::Logistic => {
                let mut s = 0.0;
                let mut g = grad;
                for (i, (z, t)) in out.iter().zip(y.iter()).enumerate() {
                    // softplus(z) - t z, stable
                    let sp = if *z > 0.0 {
                        z + (-z).exp().ln_1p()
                    } else {
                        z.exp().ln_1p()
                    };
                    s += sp - t * z;
                    if let Some(g) = g.as_deref_mut() {
                        g[i] = (sigmoid(*z) - t) / b;
                    }
                }
                s / b
            }
        }
    }

    fn l2_term(&self, l2: f64) -> f64 {
        l2 * self.weights.iter().map(|w| w.norm_squared()).sum::<f64>()
    }

    /// Forward pass with the given dropout masks into `ws` (standardised input `xs`).
    fn forward_ws(&self, xs: &DMatrix<f64>, ws: &mut Workspace, use_masks: bool) {
        let last = self.weights.len() - 1;
        ws.a[0].as_mut_slice().copy_from_slice(xs.as_slice());
        for l in 0..=last {
            let (a_in, rest) = ws.a.split_at_mut(l + 1);
            let z = &mut ws.z[l];
            let w = &self.weights[l];
            let n = z.ncols();
            dense::gemm(
                w.nrows(),
                w.ncols(),
                n,
                w.as_slice(),
                a_in[l].as_slice(),
                Some(self.biases[l].as_slice()),
                z.as_mut_slice(),
            );
            if l < last {
                // slices, not nalgebra's iterators: those are generic over strides and
                // were a third of a retrain's time in these loops (perf, |D| = 25k)
                let a_next = rest[0].as_mut_slice();
                let z = z.as_slice();
                if use_masks {
                    let m = ws.mask[l].as_slice();
                    for ((an, zv), mv) in a_next.iter_mut().zip(z).zip(m) {
                        *an = zv.max(0.0) * mv;
                    }
                } else {
                    for (an, zv) in a_next.iter_mut().zip(z) {
                        *an = zv.max(0.0);
                    }
                }
            }
        }
    }

    /// Backward pass after [`Self::forward_ws`]; `ws.delta[last]` must hold dLoss/dOut.
    fn backward_ws(&self, ws: &mut Workspace, use_masks: bool, l2: f64, g: &mut Grads) {
        let last = self.weights.len() - 1;
        for l in (0..=last).rev() {
            let (wout, win) = self.weights[l].shape();
            let b = ws.delta[l].ncols();
            // dW = delta a^T: (out x batch) (batch x in), a^T read in place
            dense::gemm_at(
                wout,
                b,
                win,
                ws.delta[l].as_slice(),
                ws.a[l].as_slice(),
                None,
                g.weights[l].as_mut_slice(),
            );
            if l2 > 0.0 {
                let gw = g.weights[l].as_mut_slice();
                for (gv, w) in gw.iter_mut().zip(self.weights[l].as_slice()) {
                    *gv += 2.0 * l2 * w;
                }
            }
            let gb = g.biases[l].as_mut_slice();
            gb.fill(0.0);
            for c in ws.delta[l].as_slice().chunks_exact(wout) {
                for (s, d) in gb.iter_mut().zip(c) {
                    *s += d;
                }
            }
            if l > 0 {
                // delta_prev = W^T delta: (in x out) (out x batch)
                dense::transpose(wout, win, self.weights[l].as_slice(), &mut ws.wt);
                let (lo, hi) = ws.delta.split_at_mut(l);
                let dprev = &mut lo[l - 1];
                dense::gemm(
                    win,
                    wout,
                    b,
                    &ws.wt,
                    hi[0].as_slice(),
                    None,
                    dprev.as_mut_slice(),
                );
                let z = ws.z[l - 1].as_slice();
                let dprev = dprev.as_mut_slice();
                if use_masks {
                    let m = ws.mask[l - 1].as_slice();
                    for ((d, zv), mv) in dprev.iter_mut().zip(z).zip(m) {
                        *d = if *zv > 0.0 { *d * mv } else { 0.0 };
                    }
                } else {
                    // a select, not a branch: the ReLU's sign is a coin flip per entry, and
                    // the mispredicted branch was a fifth of a retrain (perf, |D| = 25k)
                    for (d, zv) in dprev.iter_mut().zip(z) {
                        *d = if *zv > 0.0 { *d } else { 0.0 };
                    }
                }
            }
        }
    }

    fn zero_grads(&self) -> Grads {
        Grads {
            weights: self
                .weights
                .iter()
                .map(|w| DMatrix::zeros(w.nrows(), w.ncols()))
                .collect(),
            biases: self
                .biases
                .iter()
                .map(|b| DVector::zeros(b.len()))
                .collect(),
        }
    }

    /// Loss (data term + `l2 * sum ||W||^2`) and its gradient on standardised inputs `xs` and
    /// targets `ys`, with optional fixed dropout masks (one per hidden layer, `width x n`, values
    /// 0 or 1/(1-p)). Exposed for gradient checks.
    pub fn loss_and_grad(
        &self,
        xs: &DMatrix<f64>,
        ys: &DMatrix<f64>,
        masks: Option<&[DMatrix<f64>]>,
        l2: f64,
    ) -> (f64, Grads) {
        let widths = self.spec.widths();
        let mut ws = Workspace::new(&widths, xs.ncols());
        if let Some(m) = masks {
            for (dst, src) in ws.mask.iter_mut().zip(m) {
                dst.copy_from(src);
            }
        }
        self.forward_ws(xs, &mut ws, masks.is_some());
        let last = self.weights.len() - 1;
        let mut dout = DMatrix::zeros(self.spec.output, xs.ncols());
        let loss = self.data_loss(&ws.z[last], ys, Some(&mut dout)) + self.l2_term(l2);
        ws.delta[last] = dout;
        let mut g = self.zero_grads();
        self.backward_ws(&mut ws, masks.is_some(), l2, &mut g);
        (loss, g)
    }

    /// Loss only (see [`Self::loss_and_grad`]).
    pub fn loss_value(
        &self,
        xs: &DMatrix<f64>,
        ys: &DMatrix<f64>,
        masks: Option<&[DMatrix<f64>]>,
        l2: f64,
    ) -> f64 {
        self.loss_and_grad(xs, ys, masks, l2).0
    }

    /// Mutable access to the parameters (for gradient checks and tests).
    pub fn params_mut(&mut self) -> (&mut [DMatrix<f64>], &mut [DVector<f64>]) {
        (&mut self.weights, &mut self.biases)
    }

    /// Fits the standardisers on `x` (`input x n`) and `y` (`output x n`), then trains from the
    /// current weights with Adam on minibatches, keeping the weights of the best validation
    /// epoch. Deterministic given `seed`.
    pub fn fit(
        &mut self,
        x: &DMatrix<f64>,
        y: &DMatrix<f64>,
        cfg: &TrainConfig,
        seed: u64,
    ) -> Result<FitReport, NnError> {
        cfg.check()?;
        self.check_fit_data(x, y)?;
        let mut r: CoreRng = rng::rng_from_key(rng::derive(seed, 0xF17));
        let (val_idx, mut train_idx) = split_validation(&mut r, x.ncols(), cfg.val_fraction);
        let (xs, ys) = self.fit_standardizers(x, y, &train_idx);
        let (xval, yval) = (
            xs.select_columns(val_idx.iter()),
            ys.select_columns(val_idx.iter()),
        );
        let mut trainer = Trainer::new(self, cfg.batch_size.min(train_idx.len()));
        let (max_epochs, patience) = cfg.epoch_budget(train_idx.len().div_ceil(trainer.batch));
        let mut best = Best {
            loss: f64::INFINITY,
            epoch: 0,
            weights: self.weights.clone(),
            biases: self.biases.clone(),
        };
        let mut epochs_run = 0;
        let mut train_loss = f64::NAN;
        for epoch in 0..max_epochs {
            epochs_run = epoch + 1;
            rng::shuffle(&mut r, &mut train_idx);
            train_loss = self.train_epoch(&mut trainer, (&xs, &ys), &train_idx, cfg, &mut r)?;
            if val_idx.is_empty() {
                continue;
            }
            let vl = self.data_loss(&self.predict_std(&xval), &yval, None);
            if !vl.is_finite() {
                return Err(NnError::Diverged);
            }
            if vl < best.loss {
                best = Best {
                    loss: vl,
                    epoch,
                    weights: self.weights.clone(),
                    biases: self.biases.clone(),
                };
            } else if patience > 0 && epoch - best.epoch >= patience {
                break;
            }
        }
        let (val_loss, best_epoch) = if val_idx.is_empty() {
            (f64::NAN, epochs_run.saturating_sub(1))
        } else {
            self.weights = best.weights;
            self.biases = best.biases;
            (best.loss, best.epoch)
        };
        Ok(FitReport {
            epochs_run,
            best_epoch,
            train_loss,
            val_loss,
            val_indices: val_idx,
        })
    }

    /// `x` and `y` are non-empty, shaped for this network and finite.
    fn check_fit_data(&self, x: &DMatrix<f64>, y: &DMatrix<f64>) -> Result<(), NnError> {
        let n = x.ncols();
        if n == 0 {
            return Err(NnError::Empty);
        }
        if x.nrows() != self.spec.input || y.nrows() != self.spec.output || y.ncols() != n {
            return Err(NnError::Shape(format!(
                "x {:?}, y {:?} for a {:?} network",
                x.shape(),
                y.shape(),
                self.spec.widths()
            )));
        }
        if !x.iter().chain(y.iter()).all(|v| v.is_finite()) {
            return Err(NnError::NonFinite);
        }
        Ok(())
    }

    /// Fits the input (and, for MSE, output) standardisers on the training columns; returns
    /// all of `x` and `y` in standardised units.
    fn fit_standardizers(
        &mut self,
        x: &DMatrix<f64>,
        y: &DMatrix<f64>,
        train_idx: &[usize],
    ) -> (DMatrix<f64>, DMatrix<f64>) {
        let xtr = x.select_columns(train_idx.iter());
        self.x_norm = Standardizer::fit(&xtr);
        self.y_norm = match self.loss {
            Loss::Mse => Standardizer::fit(&y.select_columns(train_idx.iter())),
            Loss::Logistic => Standardizer::identity(1),
        };
        let xs = self.x_norm.apply_matrix(x);
        let ys = match self.loss {
            Loss::Mse => self.y_norm.apply_matrix(y),
            Loss::Logistic => y.clone(),
        };
        (xs, ys)
    }

    /// One pass over `train_idx` (already shuffled) in minibatches; the mean data loss.
    fn train_epoch(
        &mut self,
        t: &mut Trainer,
        (xs, ys): (&DMatrix<f64>, &DMatrix<f64>),
        train_idx: &[usize],
        cfg: &TrainConfig,
        r: &mut CoreRng,
    ) -> Result<f64, NnError> {
        let mut sum_loss = 0.0;
        for chunk in train_idx.chunks(t.batch) {
            let l = self.train_step(t, (xs, ys), chunk, cfg, r)?;
            sum_loss += l * chunk.len() as f64;
        }
        Ok(sum_loss / train_idx.len() as f64)
    }

    /// Forward, backward and one Adam step on the columns `chunk`; the batch's data loss.
    fn train_step(
        &mut self,
        t: &mut Trainer,
        (xs, ys): (&DMatrix<f64>, &DMatrix<f64>),
        chunk: &[usize],
        cfg: &TrainConfig,
        r: &mut CoreRng,
    ) -> Result<f64, NnError> {
        let b = t.batches.get(chunk.len());
        let (dx, dy) = (xs.nrows(), ys.nrows());
        let (bx, by) = (b.x.as_mut_slice(), b.y.as_mut_slice());
        let (sx, sy) = (xs.as_slice(), ys.as_slice());
        for (j, &i) in chunk.iter().enumerate() {
            bx[j * dx..(j + 1) * dx].copy_from_slice(&sx[i * dx..(i + 1) * dx]);
            by[j * dy..(j + 1) * dy].copy_from_slice(&sy[i * dy..(i + 1) * dy]);
        }
        let use_masks = t.dropout.is_some();
        if let Some(d) = &t.dropout {
            d.draw(&mut b.ws.mask, r);
        }
        self.forward_ws(&b.x, &mut b.ws, use_masks);
        let last = self.weights.len() - 1;
        let l = self.data_loss(&b.ws.z[last], &b.y, Some(&mut b.ws.delta[last]));
        if !l.is_finite() {
            return Err(NnError::Diverged);
        }
        self.backward_ws(&mut b.ws, use_masks, cfg.l2, &mut t.grads);
        t.adam.step(
            &mut self.weights,
            &mut self.biases,
            &t.grads.weights,
            &t.grads.biases,
            cfg.learning_rate,
        );
        Ok(l)
    }
}

/// The first `floor(n * val_fraction)` of a seeded permutation of `0..n` validate (none if
/// that leaves no training sample), the rest train: `(validation, training)` indices.
fn split_validation(r: &mut CoreRng, n: usize, val_fraction: f64) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..n).collect();
    rng::shuffle(r, &mut order);
    let n_val = (n as f64 * val_fraction).floor() as usize;
    let n_val = if n - n_val < 1 { 0 } else { n_val };
    let (val_idx, train_idx) = order.split_at(n_val);
    (val_idx.to_vec(), train_idx.to_vec())
}

/// The best validation epoch so far and its parameters.
struct Best {
    loss: f64,
    epoch: usize,
    weights: Vec<DMatrix<f64>>,
    biases: Vec<DVector<f64>>,
}

/// Inverted dropout during training: a unit is kept with probability `keep` and then scaled
/// by `1 / keep`.
struct Dropout {
    keep: f64,
    /// `keep` as a threshold on 32 random bits.
    threshold: u64,
}

impl Dropout {
    fn new(p: f64) -> Option<Self> {
        let keep = 1.0 - p;
        (p > 0.0).then_some(Dropout {
            keep,
            threshold: (keep * 4_294_967_296.0) as u64,
        })
    }

    /// Fills every mask with 0 or `1 / keep`, two entries from each 64 random bits.
    fn draw(&self, masks: &mut [DMatrix<f64>], r: &mut CoreRng) {
        // branch-free: `1 / keep` or +0.0 by masking its bits (the same values as a select)
        let scale = (1.0 / self.keep).to_bits();
        let thr = self.threshold;
        let kept =
            move |bits: u64| f64::from_bits(scale & 0u64.wrapping_sub(u64::from(bits < thr)));
        for m in masks.iter_mut() {
            let mut pairs = m.as_mut_slice().chunks_exact_mut(2);
            for p in &mut pairs {
                let bits = rng::bits(r);
                p[0] = kept(bits & 0xFFFF_FFFF);
                p[1] = kept(bits >> 32);
            }
            if let [last] = pairs.into_remainder() {
                *last = kept(rng::bits(r) & 0xFFFF_FFFF);
            }
        }
    }
}

/// A minibatch's inputs, targets and workspace (standardised units).
struct Batch {
    x: DMatrix<f64>,
    y: DMatrix<f64>,
    ws: Workspace,
}

impl Batch {
    fn new(widths: &[usize], b: usize) -> Self {
        Batch {
            x: DMatrix::zeros(widths[0], b),
            y: DMatrix::zeros(widths[widths.len() - 1], b),
            ws: Workspace::new(widths, b),
        }
    }
}

/// The full-size batch, and the shorter last one of an epoch when the batch size does not
/// divide the training set.
struct Batches {
    widths: Vec<usize>,
    full: Batch,
    tail: Option<Batch>,
}

impl Batches {
    fn get(&mut self, b: usize) -> &mut Batch {
        if b == self.full.ws.batch {
            return &mut self.full;
        }
        if self.tail.as_ref().is_none_or(|t| t.ws.batch != b) {
            self.tail = Some(Batch::new(&self.widths, b));
        }
        self.tail.get_or_insert_with(|| Batch::new(&self.widths, b))
    }
}

/// What training keeps between steps besides the network.
struct Trainer {
    batch: usize,
    batches: Batches,
    grads: Grads,
    adam: Adam,
    dropout: Option<Dropout>,
}

impl Trainer {
    fn new(net: &Mlp, batch: usize) -> Self {
        let widths = net.spec.widths();
        Trainer {
            batch,
            batches: Batches {
                full: Batch::new(&widths, batch),
                tail: None,
                widths,
            },
            grads: net.zero_grads(),
            adam: Adam::new(&net.weights, &net.biases),
            dropout: Dropout::new(net.spec.dropout),
        }
    }
}

/// Metadata of a stored network (architecture and loss); weights and standardisation are
/// tensors `{prefix}.w{l}`, `{prefix}.b{l}`, `{prefix}.x_mean`, `{prefix}.x_scale`,
/// `{prefix}.y_mean`, `{prefix}.y_scale`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpMeta {
    pub spec: MlpSpec,
    pub loss: Loss,
}

impl Mlp {
    /// Deterministic forward pass of one sample into `out` (data units), using `scratch`
    /// (grown on first use, then reused: no allocation after warm-up).
    pub fn forward_into(&self, x: &[f64], out: &mut [f64], scratch: &mut Vec<f64>) {
        let maxw = self
            .weights
            .iter()
            .map(|w| w.nrows())
            .fold(self.spec.input, usize::max);
        // small nets (every width <= 64) run on the stack, larger ones in `scratch`
        let mut stack = [0.0f64; 128];
        let buf: &mut [f64] = if maxw <= 64 {
            &mut stack[..2 * maxw]
        } else {
            if scratch.len() < 2 * maxw {
                scratch.resize(2 * maxw, 0.0);
            }
            &mut scratch[..2 * maxw]
        };
        let (a, b) = buf.split_at_mut(maxw);
        self.x_norm.apply(x, &mut a[..self.spec.input]);
        let last = self.weights.len() - 1;
        let (mut cur, mut nxt) = (a, b);
        for l in 0..=last {
            let w = &self.weights[l];
            let (wo, wi) = w.shape();
            let ws = w.as_slice();
            let z = &mut nxt[..wo];
            z.copy_from_slice(self.biases[l].as_slice());
            for (j, &aj) in cur[..wi].iter().enumerate() {
                let col = &ws[j * wo..(j + 1) * wo];
                for (zo, wv) in z.iter_mut().zip(col) {
                    *zo += aj * wv;
                }
            }
            if l < last {
                for v in z.iter_mut() {
                    *v = v.max(0.0);
                }
            }
            std::mem::swap(&mut cur, &mut nxt);
        }
        let o = self.spec.output;
        match self.loss {
            Loss::Mse => self.y_norm.invert(&cur[..o], &mut out[..o]),
            Loss::Logistic => out[..o].copy_from_slice(&cur[..o]),
        }
    }

    /// The training-time forward pass with given dropout masks: every column of `x` (data
    /// units, `input x n`) through the network with `masks[l]` (`width_l x n`, entries 0 or
    /// 1/keep) multiplied into the activation of hidden layer l. Output in standardised
    /// units (`output x n`). The generic reference of the MC-dropout hot path.
    pub fn forward_masked(
        &self,
        x: &DMatrix<f64>,
        masks: &[DMatrix<f64>],
    ) -> Result<DMatrix<f64>, NnError> {
        let widths = self.spec.widths();
        let n = x.ncols();
        let ok = x.nrows() == self.spec.input
            && masks.len() == widths.len() - 2
            && masks
                .iter()
                .enumerate()
                .all(|(l, m)| m.shape() == (widths[l + 1], n));
        if !ok {
            return Err(NnError::Shape("masks do not match the network".into()));
        }
        let mut ws = Workspace::new(&widths, n);
        for (dst, m) in ws.mask.iter_mut().zip(masks) {
            dst.copy_from(m);
        }
        self.forward_ws(&self.x_norm.apply_matrix(x), &mut ws, true);
        Ok(ws.z[widths.len() - 2].clone())
    }

    /// Writes the tensors under `prefix` and returns the metadata to store beside them.
    pub fn write(&self, w: &mut super::tensors::TensorWriter, prefix: &str) -> MlpMeta {
        for l in 0..self.weights.len() {
            w.put_matrix(&format!("{prefix}.w{l}"), &self.weights[l]);
            w.put_vec(&format!("{prefix}.b{l}"), self.biases[l].as_slice());
        }
        self.x_norm.write(w, &format!("{prefix}.x"));
        self.y_norm.write(w, &format!("{prefix}.y"));
        MlpMeta {
            spec: self.spec.clone(),
            loss: self.loss,
        }
    }

    /// Reads a network written by [`Mlp::write`].
    pub fn read(
        r: &super::tensors::TensorReader<'_>,
        prefix: &str,
        meta: &MlpMeta,
    ) -> Result<Mlp, super::tensors::TensorError> {
        use super::tensors::TensorError;
        meta.spec
            .check()
            .map_err(|e| TensorError::Metadata(e.to_string()))?;
        let widths = meta.spec.widths();
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for l in 0..widths.len() - 1 {
            weights.push(r.matrix(&format!("{prefix}.w{l}"), widths[l + 1], widths[l])?);
            biases.push(r.dvector(&format!("{prefix}.b{l}"), widths[l + 1])?);
        }
        let x_norm = Standardizer::read(r, &format!("{prefix}.x"), meta.spec.input)?;
        let y_norm = Standardizer::read(r, &format!("{prefix}.y"), meta.spec.output)?;
        Mlp::from_parts(
            meta.spec.clone(),
            meta.loss,
            weights,
            biases,
            x_norm,
            y_norm,
        )
        .map_err(|e| TensorError::Metadata(format!("{prefix}: {e}")))
    }
}

#[inline]
pub fn sigmoid(z: f64) -> f64 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toy(n: usize, seed: u64) -> (DMatrix<f64>, DMatrix<f64>) {
        let mut r = rng::rng_from_key(seed);
        let x = DMatrix::from_fn(3, n, |_, _| rng::uniform(&mut r) * 2.0 - 1.0);
        let y = DMatrix::from_fn(2, n, |i, j| {
            if i == 0 {
                (2.0 * x[(0, j)]).sin() + x[(1, j)] * x[(2, j)]
            } else {
                x[(0, j)].abs() - 0.5 * x[(2, j)]
            }
        });
        (x, y)
    }

    fn check_grad(
        net: &Mlp,
        xs: &DMatrix<f64>,
        ys: &DMatrix<f64>,
        masks: Option<&[DMatrix<f64>]>,
        l2: f64,
    ) {
        // non-zero biases: with zero biases a sample whose inputs to a unit are all zero sits
        // exactly on the ReLU kink, where finite differences are meaningless
        let mut net = net.clone();
        let mut r = rng::rng_from_key(77);
        for b in net.biases.iter_mut() {
            b.apply(|v| *v = 0.1 * rng::normal(&mut r));
        }
        let net = &net;
        let (_, g) = net.loss_and_grad(xs, ys, masks, l2);
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for l in 0..net.num_layers() {
            for k in 0..net.weights[l].len() + net.biases[l].len() {
                let mut p = net.clone();
                let mut m = net.clone();
                let nw = net.weights[l].len();
                let analytic = if k < nw {
                    p.weights[l].as_mut_slice()[k] += h;
                    m.weights[l].as_mut_slice()[k] -= h;
                    g.weights[l].as_slice()[k]
                } else {
                    p.biases[l][k - nw] += h;
                    m.biases[l][k - nw] -= h;
                    g.biases[l][k - nw]
                };
                let fd =
                    (p.loss_value(xs, ys, masks, l2) - m.loss_value(xs, ys, masks, l2)) / (2.0 * h);
                let err = (fd - analytic).abs() / (1e-6 + fd.abs().max(analytic.abs()));
                worst = worst.max(err);
                assert!(
                    err < 1e-5 || (fd - analytic).abs() < 1e-8,
                    "layer {l} param {k}: fd {fd} analytic {analytic}"
                );
            }
        }
        assert!(worst < 1e-5, "worst relative error {worst}");
    }

    #[test]
    fn gradients_match_finite_differences() {
        let (x, y) = toy(17, 1);
        let net = Mlp::new(MlpSpec::new(3, &[7, 5], 2, 0.0), Loss::Mse, 3).unwrap();
        check_grad(&net, &x, &y, None, 0.0);
        check_grad(&net, &x, &y, None, 0.01);
        // with fixed dropout masks
        let dnet = Mlp::new(MlpSpec::new(3, &[7, 5], 2, 0.3), Loss::Mse, 4).unwrap();
        let mut r = rng::rng_from_key(9);
        let masks: Vec<DMatrix<f64>> = [7usize, 5]
            .iter()
            .map(|&w| {
                DMatrix::from_fn(w, 17, |_, _| {
                    if rng::uniform(&mut r) < 0.7 {
                        1.0 / 0.7
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        check_grad(&dnet, &x, &y, Some(&masks), 0.01);
        // logistic loss
        let lnet = Mlp::new(MlpSpec::new(3, &[6], 1, 0.0), Loss::Logistic, 5).unwrap();
        let yl = DMatrix::from_fn(1, 17, |_, j| if x[(0, j)] > 0.0 { 1.0 } else { 0.0 });
        check_grad(&lnet, &x, &yl, None, 0.001);
    }

    #[test]
    fn learns_a_nonlinear_map_and_is_deterministic() {
        let (x, y) = toy(600, 11);
        let (xt, yt) = toy(200, 12);
        let cfg = TrainConfig {
            epochs: 150,
            patience: 30,
            learning_rate: 3e-3,
            l2: 0.0,
            ..Default::default()
        };
        let mut net = Mlp::new(MlpSpec::new(3, &[32, 32], 2, 0.0), Loss::Mse, 7).unwrap();
        let rep = net.fit(&x, &y, &cfg, 42).unwrap();
        let pred = net.predict_batch(&xt);
        let mse: f64 = (&pred - &yt).norm_squared() / yt.len() as f64;
        let var: f64 = yt.iter().map(|v| v * v).sum::<f64>() / yt.len() as f64;
        assert!(
            mse < 0.02 * var,
            "held-out mse {mse} vs signal power {var}, report {rep:?}"
        );
        let mut net2 = Mlp::new(MlpSpec::new(3, &[32, 32], 2, 0.0), Loss::Mse, 7).unwrap();
        let rep2 = net2.fit(&x, &y, &cfg, 42).unwrap();
        assert_eq!(rep, rep2);
        assert_eq!(net, net2);
        // single-sample forward equals batch forward
        let one = net.forward(xt.column(3).as_slice());
        for (a, b) in one.iter().zip(pred.column(3).iter()) {
            assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    /// The dense products' portable and vector builds train the same network, bit for bit
    /// (dropout, L2, a short last batch, a validation split): a retrain does not depend on
    /// the CPU it ran on.
    #[test]
    fn portable_and_vector_training_give_the_same_network() {
        let (x, y) = toy(333, 21);
        let cfg = TrainConfig {
            epochs: 6,
            batch_size: 64,
            l2: 0.01,
            min_steps: 0,
            ..Default::default()
        };
        let train = || {
            let mut net = Mlp::new(MlpSpec::new(3, &[16, 9], 2, 0.2), Loss::Mse, 5).unwrap();
            let rep = net.fit(&x, &y, &cfg, 8).unwrap();
            (net, rep)
        };
        let (a, ra) = train();
        let (b, rb) = dense::with_portable(train);
        let (c, rc) = train();
        assert_eq!(ra, rb);
        assert_eq!(ra, rc);
        for (wa, (wb, wc)) in a.weights.iter().zip(b.weights.iter().zip(&c.weights)) {
            let bits = |w: &DMatrix<f64>| w.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(wa), bits(wb));
            assert_eq!(bits(wa), bits(wc));
        }
        assert_eq!(a, b);
        assert_eq!(a, c);
        // and training moved the weights (the comparison is not of two untrained nets)
        let fresh = Mlp::new(MlpSpec::new(3, &[16, 9], 2, 0.2), Loss::Mse, 5).unwrap();
        assert_ne!(a.weights, fresh.weights);
    }

    #[test]
    fn rejects_bad_input() {
        let mut net = Mlp::new(MlpSpec::new(3, &[4], 2, 0.0), Loss::Mse, 1).unwrap();
        let x = DMatrix::from_element(3, 4, f64::NAN);
        let y = DMatrix::zeros(2, 4);
        assert_eq!(
            net.fit(&x, &y, &TrainConfig::default(), 0),
            Err(NnError::NonFinite)
        );
        let x = DMatrix::zeros(2, 4);
        assert!(matches!(
            net.fit(&x, &y, &TrainConfig::default(), 0),
            Err(NnError::Shape(_))
        ));
        assert!(Mlp::new(MlpSpec::new(3, &[0], 2, 0.0), Loss::Mse, 1).is_err());
        assert!(Mlp::new(MlpSpec::new(3, &[2], 2, 1.0), Loss::Mse, 1).is_err());
    }
}
