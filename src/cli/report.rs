//! `upres run --report`: the per-frame quality report (JSON) and its summary on stderr.

use super::error::{CliError, Exit};
use serde::Serialize;
use std::path::{Path, PathBuf};
use upres::qa::FrameQa;

/// One frame of the report.
#[derive(Serialize)]
struct Entry {
    frame: i64,
    #[serde(flatten)]
    qa: FrameQa,
}

/// The report file's content.
#[derive(Serialize)]
struct Doc<'a> {
    /// What the numbers mean (lengths in λc unless named `_lf`).
    units: &'a str,
    lambda_c: f32,
    lambda_f: f32,
    frames: &'a [Entry],
}

/// The report of a run: rewritten (atomically) after every frame, so that a stopped run
/// leaves the frames it finished.
pub(crate) struct Report {
    path: PathBuf,
    lambda_c: f32,
    lambda_f: f32,
    frames: Vec<Entry>,
}

impl Report {
    pub(crate) fn new(path: &Path, lambda_c: f32, lambda_f: f32) -> Report {
        Report {
            path: path.to_path_buf(),
            lambda_c,
            lambda_f,
            frames: Vec::new(),
        }
    }

    /// Adds frame `frame` and rewrites the file.
    pub(crate) fn add(&mut self, frame: i64, qa: FrameQa) -> Result<(), CliError> {
        self.frames.push(Entry { frame, qa });
        let doc = Doc {
            units:
                "lengths in lambda_c unless named _lf (lambda_f); fractions of the surface points",
            lambda_c: self.lambda_c,
            lambda_f: self.lambda_f,
            frames: &self.frames,
        };
        write_json_file(&self.path, &doc).map_err(|e| e.context("report"))
    }

    /// The lines of the stderr summary: each measure's worst frame.
    pub(crate) fn summary(&self) -> Vec<String> {
        let f = &self.frames;
        if f.is_empty() {
            return Vec::new();
        }
        let worst = |key: &dyn Fn(&FrameQa) -> f64, high: bool| {
            f.iter()
                .map(|e| (key(&e.qa), e.frame))
                .fold(None, |b: Option<(f64, i64)>, v| match b {
                    Some(b) if (high && b.0 >= v.0) || (!high && b.0 <= v.0) => Some(b),
                    _ => Some(v),
                })
                .unwrap()
        };
        let first = &f[0];
        let med = worst(&|q| q.coarse_distance.p50 as f64, false);
        let close = worst(&|q| q.closer_than_0_4, true);
        let far = worst(&|q| q.farther_than_1_5, true);
        let clamp = worst(&|q| q.at_wave_clamp, true);
        let vclamp = worst(&|q| q.at_velocity_clamp, true);
        let rms = worst(&|q| q.wave_rms as f64, true);
        let patch = worst(&|q| q.patch_offset as f64, true);
        let mut lines = vec![
            format!(
                "distance to the coarse particles: median {:.3} λc at frame {}, lowest {:.3} λc \
                 (frame {})",
                first.qa.coarse_distance.p50, first.frame, med.0, med.1
            ),
            format!(
                "points closer than 0.4 λc: at most {:.2}% (frame {}); farther than 1.5 λc: at \
                 most {:.2}% (frame {})",
                100.0 * close.0,
                close.1,
                100.0 * far.0,
                far.1
            ),
            format!(
                "waves: RMS |d| up to {:.4} λc (frame {}); at the height clamp at most {:.2}% \
                 (frame {}), at the velocity clamp at most {:.2}% (frame {}); 4 λc patches \
                 offset by at most {:.3} λc (frame {})",
                rms.0,
                rms.1,
                100.0 * clamp.0,
                clamp.1,
                100.0 * vclamp.0,
                vclamp.1,
                patch.0,
                patch.1
            ),
        ];
        if let Some(o0) = first.qa.surface_offset {
            // A frame without a level set (no coarse particles) counts as the first.
            let mean = |q: &FrameQa| q.surface_offset.map_or(o0.mean, |o| o.mean) as f64;
            let low = worst(&|q| mean(q), false);
            let high = worst(&|q| mean(q), true);
            lines.push(format!(
                "level set's offset from the coarse surface: mean {:+.3} λc at frame {}, lowest \
                 {:+.3} λc (frame {}), highest {:+.3} λc (frame {})",
                o0.mean, first.frame, low.0, low.1, high.0, high.1
            ));
        }
        lines
    }
}

/// Writes `value` as pretty JSON to `path` (atomically): the demo's parameter file, the QA
/// report.
pub(crate) fn write_json_file<T: serde::Serialize>(
    path: &std::path::Path,
    value: &T,
) -> Result<(), CliError> {
    let json = serde_json::to_string_pretty(value).map_err(|e| CliError::new(Exit::Software, e))?;
    upres::io::atomic::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(json.as_bytes())
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))
    })
    .map_err(|e: anyhow::Error| CliError::new(Exit::CantCreat, format!("{e:#}")))
}
