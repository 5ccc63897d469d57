//! `bagger export BAG_DIR --out D.npz`: the training set D (the arbiter's queries) as a NumPy
//! `.npz`, to train a novice of one's own (README, "Bring your own novice").
//!
//! D is read through the recorder's one reader ([`bagger::record::resume`]: every file up to its
//! end, cut-off point or first bad chunk; queries deduplicated by (episode, step), the first
//! recording kept, in bag order): the set the arbiter itself trains on when it carries on.
//!
//! The archive holds one `.npy` array per field, row i of each being query i:
//!
//! | key              | dtype   | shape       |
//! |------------------|---------|-------------|
//! | `states`         | float64 | (N, obs_dim) |
//! | `expert_actions` | float64 | (N, act_dim) |
//! | `episode`        | uint32  | (N,)        |
//! | `step`           | uint32  | (N,)        |
//! | `model_version`  | uint64  | (N,)        |
//! | `mu`, `sigma`    | float64 | (N,)        |
//!
//! `np.load("D.npz")["states"]`. A query whose state or action length differs from the first
//! query's, or holds a NaN or an infinity, is left out with a warning (as `bagger train` does).
//!
//! The format: no crate that writes `.npy`/`.npz` is among this project's known packages (npyz
//! and ndarray-npy would bring ndarray, or an older zip, for a few lines of header), so the
//! `.npy` format (magic, version 1.0, a Python-literal header padded to 64 bytes, then the
//! little-endian data in C order; numpy's `format.py`) is written here, and the archive by the
//! `zip` crate (no default features: stored entries only, as `np.savez` writes them).

use std::io::{Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipWriter};

use bagger::msgs::QueriedSample;
use bagger::record::resume;

/// Options of `bagger export`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The arbiter's recording directory (`--record-dir`: its `*.mcap` files).
    pub bag: PathBuf,
    /// The `.npz` file to write.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    super::exit_on_error(run_inner(args))
}

fn run_inner(args: Args) -> anyhow::Result<()> {
    let r = resume(&args.bag).with_context(|| format!("reading {}", args.bag.display()))?;
    let (d, skipped) = Dataset::from_queries(&r.queries)
        .ok_or_else(|| anyhow!("{}: the bag holds no queries ({r})", args.bag.display()))?;
    if skipped > 0 {
        eprintln!(
            "warning: {skipped} queries left out (state or action of another length, or not finite)"
        );
    }
    d.write_npz(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    // The line scripts read: `exported N queries`.
    println!(
        "exported {} queries (obs_dim {}, act_dim {}, episodes {}) from {} to {}",
        d.len(),
        d.obs_dim,
        d.act_dim,
        d.episodes(),
        args.bag.display(),
        args.out.display()
    );
    Ok(())
}

/// D as columns.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub states: Vec<f64>,
    pub expert_actions: Vec<f64>,
    pub episode: Vec<u32>,
    pub step: Vec<u32>,
    pub model_version: Vec<u64>,
    pub mu: Vec<f64>,
    pub sigma: Vec<f64>,
}

impl Dataset {
    /// The queries whose lengths match the first usable one's; None when none is usable.
    /// Also returns how many were left out.
    pub fn from_queries(qs: &[QueriedSample]) -> Option<(Dataset, usize)> {
        let usable = |q: &QueriedSample| {
            !q.observation.is_empty()
                && !q.expert_action.is_empty()
                && q.observation
                    .iter()
                    .chain(&q.expert_action)
                    .all(|x| x.is_finite())
        };
        let first = qs.iter().find(|q| usable(q))?;
        let (obs_dim, act_dim) = (first.observation.len(), first.expert_action.len());
        let mut d = Dataset {
            obs_dim,
            act_dim,
            states: Vec::new(),
            expert_actions: Vec::new(),
            episode: Vec::new(),
            step: Vec::new(),
            model_version: Vec::new(),
            mu: Vec::new(),
            sigma: Vec::new(),
        };
        let mut skipped = 0usize;
        for q in qs {
            if !usable(q) || q.observation.len() != obs_dim || q.expert_action.len() != act_dim {
                skipped += 1;
                continue;
            }
            d.states.extend_from_slice(&q.observation);
            d.expert_actions.extend_from_slice(&q.expert_action);
            d.episode.push(q.episode);
            d.step.push(q.step);
            d.model_version.push(q.model_version);
            d.mu.push(q.mu);
            d.sigma.push(q.sigma);
        }
        Some((d, skipped))
    }

    pub fn len(&self) -> usize {
        self.episode.len()
    }

    pub fn episodes(&self) -> usize {
        let mut e = self.episode.clone();
        e.sort_unstable();
        e.dedup();
        e.len()
    }

    pub fn write_npz(&self, path: &Path) -> anyhow::Result<()> {
        // Written next to the target and renamed: a failed export leaves no half file.
        let tmp = path.with_extension("npz.partial");
        let file = std::fs::File::create(&tmp).with_context(|| format!("{}", tmp.display()))?;
        let mut zip = ZipWriter::new(file);
        let n = self.len();
        let f8 = |v: &[f64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let u4 = |v: &[u32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let u8_ = |v: &[u64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let arrays: [(&str, &str, Vec<usize>, Vec<u8>); 7] = [
            ("states", "<f8", vec![n, self.obs_dim], f8(&self.states)),
            (
                "expert_actions",
                "<f8",
                vec![n, self.act_dim],
                f8(&self.expert_actions),
            ),
            ("episode", "<u4", vec![n], u4(&self.episode)),
            ("step", "<u4", vec![n], u4(&self.step)),
            ("model_version", "<u8", vec![n], u8_(&self.model_version)),
            ("mu", "<f8", vec![n], f8(&self.mu)),
            ("sigma", "<f8", vec![n], f8(&self.sigma)),
        ];
        for (name, descr, shape, data) in &arrays {
            add_npy(&mut zip, name, descr, shape, data)?;
        }
        let mut file = zip.finish().context("finishing the zip archive")?;
        file.flush()?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
            .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
        Ok(())
    }
}

fn add_npy<W: Write + Seek>(
    zip: &mut ZipWriter<W>,
    name: &str,
    descr: &str,
    shape: &[usize],
    data: &[u8],
) -> anyhow::Result<()> {
    let header = npy_header(descr, shape);
    let opts = SimpleFileOptions::default()
        .compression_method(CompressionMethod::Stored)
        .large_file(header.len() + data.len() >= u32::MAX as usize);
    zip.start_file(format!("{name}.npy"), opts)
        .with_context(|| format!("{name}.npy"))?;
    zip.write_all(&header)?;
    zip.write_all(data)?;
    Ok(())
}

/// The `.npy` version 1.0 header: magic, version, header length (u16 LE), then the header dict
/// padded with spaces and a newline so that the data starts at a multiple of 64 bytes.
pub fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {dims}, }}");
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    // The dict of a few shapes is far under 65535 bytes.
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_npy_header_is_aligned_and_names_the_shape() {
        for shape in [vec![3usize], vec![0, 4], vec![123_456, 11]] {
            let h = npy_header("<f8", &shape);
            assert_eq!(h.len() % 64, 0, "{shape:?}");
            assert_eq!(&h[..8], b"\x93NUMPY\x01\x00");
            let len = u16::from_le_bytes([h[8], h[9]]) as usize;
            assert_eq!(len + 10, h.len());
            assert_eq!(h.last(), Some(&b'\n'));
            let text = std::str::from_utf8(&h[10..]).unwrap();
            assert!(text.contains("'descr': '<f8'"));
        }
        let h = npy_header("<u4", &[7]);
        assert!(std::str::from_utf8(&h[10..])
            .unwrap()
            .contains("'shape': (7,)"));
        let h = npy_header("<f8", &[7, 2]);
        assert!(std::str::from_utf8(&h[10..])
            .unwrap()
            .contains("'shape': (7, 2)"));
    }
}
