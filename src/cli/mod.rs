//! The `upres` command-line program: argument parsing, logging, exit codes and the
//! subcommands.
//!
//! The binary (`src/main.rs`) only calls [`main`]; everything else lives here so it can be
//! tested and reused.

pub(crate) mod bench;
#[cfg(feature = "vdb")]
mod complete;
#[cfg(feature = "vdb")]
pub(crate) mod convert;
#[cfg(feature = "vdb")]
pub(crate) mod demo;
pub(crate) mod error;
pub(crate) mod estimate;
pub(crate) mod formats;
pub(crate) mod frames;
#[cfg(feature = "vdb")]
pub(crate) mod info;
pub(crate) mod logging;
pub(crate) mod outputs;
pub(crate) mod params;
#[cfg(feature = "vdb")]
pub(crate) mod preview;
pub(crate) mod report;
pub(crate) mod run;
pub(crate) mod signals;
#[cfg(feature = "vdb")]
pub(crate) mod surface;
// Without the `vdb` feature the level-set settings are checked but no level set is made.
#[cfg_attr(not(feature = "vdb"), allow(dead_code))]
pub(crate) mod surfacing;
#[cfg(all(feature = "vdb", feature = "test-hooks"))]
pub(crate) mod vdb_fixture;

use clap::{ArgAction, Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

pub(crate) use error::{CliError, Exit};

/// Exit codes, shown in `--help` and the README.
pub(crate) const EXIT_CODES_HELP: &str = "\
Exit codes:
  0   success
  2   usage error (unknown flag, missing argument: reported by the argument parser)
  64  bad parameter or argument value (out of range, unknown --set key, bad frame pattern
      or range, output pattern that designates an input, checkpoint made with other
      parameters)
  65  bad input data (unreadable or truncated PLY, missing x/y/z, NaN positions, empty frame,
      duplicate ids, damaged checkpoint, damaged or unusable .vdb file)
  66  missing input (no file matches the pattern, a frame missing inside the range, missing
      parameter file)
  70  internal error (a bug: please report it with the log)
  73  cannot create an output file or directory
  74  other I/O error (read or write failure)
  130 stopped by SIGINT (Ctrl-C), 143 stopped by SIGTERM (run and surface: the outputs
      written are complete; the message says how to resume)";

const IO: &str = "Input/output";
const PARAMS: &str = "Parameters (file < --set < dedicated flags)";
const EXEC: &str = "Execution";
const VDB: &str = "OpenVDB, level set and mesh";

/// Surface turbulence up-res for particle liquid simulations (Mercier et al. 2015).
#[derive(Parser, Debug)]
#[command(
    name = "upres",
    version,
    about = "Surface turbulence up-res for particle-based liquid simulations (Mercier et al. 2015)",
    long_about = "Surface turbulence up-res for particle-based liquid simulations (Mercier et al. \
                  2015): reads a sequence of coarse particle frames (FLIP, SPH, ...), tracks a \
                  high-resolution layer of surface points on them and simulates surface waves \
                  on those points; writes one point cloud per frame.",
    after_help = EXIT_CODES_HELP,
    propagate_version = true
)]
pub(crate) struct Cli {
    /// More log output: -v info (one line per frame), -vv debug, -vvv trace. Without -v/-q,
    /// RUST_LOG is honoured (default: warnings and errors).
    #[arg(short, long, action = ArgAction::Count, global = true)]
    pub(crate) verbose: u8,
    /// Only print errors (no progress bar, no summary).
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub(crate) quiet: bool,
    #[command(subcommand)]
    pub(crate) command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub(crate) enum Command {
    /// Up-res a sequence of coarse particle frames (PLY or VDB points) into surface point
    /// frames (PLY or VDB points), level sets and meshes.
    #[command(after_help = RUN_HELP)]
    Run(Box<RunArgs>),
    /// Simulate a coarse liquid with the built-in FLIP solver, up-res it, and write VDB
    /// points, level sets and side-by-side previews (coarse left, up-resed right).
    ///
    /// The "before" (left half, grid `coarse`) is a smoothed particle surface as an artist
    /// makes one from the FLIP cache: OpenVDB's particle rasterization (spheres of radius
    /// λc), eroded by λc/4 to the up-resed surface's radius (0.75 λc), then one Gaussian
    /// pass of its LevelSetFilter.
    /// The "after" (right half, grid `surface`) is the up-resed surface. --eye, --look-at
    /// and --fov set the previews' camera (default: framed on the first frame).
    #[cfg(feature = "vdb")]
    Demo(demo::DemoArgs),
    /// Time the engine on synthetic scenes (per-stage seconds in the layout of the paper's
    /// Table 1, surface points, peak memory).
    ///
    /// Before and after the frames two fixed workloads run on every thread, the "machine
    /// reference" (memory-bound) and the "compute reference" (compute-bound): the same build
    /// gives the same figures on an idle machine, so they show how busy the machine was.
    Bench(BenchArgs),
    /// Turn up-resed surface point frames (PLY or VDB points with normals) into level sets
    /// and/or meshes, each frame independently.
    #[cfg(feature = "vdb")]
    Surface(surface::SurfaceArgs),
    /// List the grids of a .vdb file: types, classes, voxel sizes, point counts, attributes.
    #[cfg(feature = "vdb")]
    Info(info::InfoArgs),
    /// Render a level set .vdb to a PNG with OpenVDB's ray tracer.
    #[cfg(feature = "vdb")]
    Preview(preview::PreviewArgs),
    /// Convert a particle file between PLY and VDB points (P, v, id).
    #[cfg(feature = "vdb")]
    Convert(convert::ConvertArgs),
    /// Internal: reads a .vdb file in an isolated process for the parent `upres`.
    #[cfg(feature = "vdb")]
    #[command(name = "__vdb-worker", hide = true)]
    VdbWorker {
        /// The job (JSON).
        job: String,
    },
    /// Internal (feature `test-hooks`): writes VDB test fixtures.
    #[cfg(all(feature = "vdb", feature = "test-hooks"))]
    #[command(name = "__vdb-fixture", hide = true)]
    VdbFixture(vdb_fixture::FixtureArgs),
}

const RUN_HELP: &str = "\
Frame patterns: $F (unpadded), $F4 / ${F4} (4 digits), #### (one # per digit), %04d.
Frame ranges (inclusive): 42, 1-100, 1001-1100x2 (every 2nd frame), 1-10,20-30.
The frames of the range must all exist: the surface is simulated frame to frame, a gap
would break its temporal coherence.

Inputs and outputs by extension: .ply, or .vdb (OpenVDB points; --points-grid picks the
grid). --levelset-out writes a narrow-band level set (grid `surface`), --mesh-out an .obj or
.ply mesh of it; --colliders reads FloatGrid level sets as obstacles.

Examples:
  upres run 'flip/part.$F4.ply' --points-out 'surf/surf.$F4.ply' --lambda-c 0.05
  upres run 'flip/part.$F4.vdb' --points-out 'surf/surf.$F4.vdb' \\
      --levelset-out 'surf/ls.$F4.vdb' --colliders 'col/col.$F4.vdb' --lambda-c 0.05
  upres run 'flip/part.####.ply' -o 'surf/surf.####.ply' --frames 1001-1100 \\
      --params shot.toml --set wave_speed=8 --state ckpt/ --resume

Exit codes: 0 ok, 2 usage, 64 bad parameter, 65 bad input data, 66 missing input,
70 internal error, 73 cannot create output, 74 I/O error, 130 / 143 stopped by SIGINT /
SIGTERM (see `upres --help`).";

/// Engine parameters: a file, generic `--set key=value` patches and dedicated flags.
#[derive(Args, Debug, Clone, Default)]
pub(crate) struct ParamArgs {
    /// Parameter file (.json or .toml; keys as in docs/parameters.md).
    #[arg(long = "params", value_name = "FILE", help_heading = PARAMS)]
    pub(crate) params_file: Option<PathBuf>,
    /// Set any parameter, e.g. --set wave_speed=4 --set octaves=3 (values are JSON;
    /// repeatable; applied after the file, before the dedicated flags).
    #[arg(long = "set", value_name = "KEY=VALUE", action = ArgAction::Append, help_heading = PARAMS)]
    pub(crate) set: Vec<String>,
    /// Coarse length λc in world units (the FLIP cell size). Estimated from the first frame
    /// when neither given here nor in the parameter file.
    #[arg(long, value_name = "LEN", help_heading = PARAMS)]
    pub(crate) lambda_c: Option<f32>,
    /// Fine spacing λf in world units (exclusive with --upres-factor).
    #[arg(long, value_name = "LEN", conflicts_with = "upres_factor", help_heading = PARAMS)]
    pub(crate) lambda_f: Option<f32>,
    /// Up-res factor λc/λf (default 4).
    #[arg(long, value_name = "K", help_heading = PARAMS)]
    pub(crate) upres_factor: Option<f32>,
    /// Frames per second of the input sequence (default 24).
    #[arg(long, value_name = "F", help_heading = PARAMS)]
    pub(crate) fps: Option<f32>,
    /// Maintenance iterations per frame after the first (default 5).
    #[arg(long, value_name = "N", help_heading = PARAMS)]
    pub(crate) iterations: Option<u32>,
    /// Maintenance iterations on the first frame (default 30).
    #[arg(long, value_name = "N", help_heading = PARAMS)]
    pub(crate) iterations_first: Option<u32>,
    /// Wave speed (× λc per second; default 8).
    #[arg(long, value_name = "C", help_heading = PARAMS)]
    pub(crate) wave_speed: Option<f32>,
    /// Maximum oscillator amplitude, `seed_amplitude` (× λc; default 0.125).
    #[arg(long, value_name = "A", help_heading = PARAMS)]
    pub(crate) amplitude: Option<f32>,
    /// Number of seeding octaves (default 2).
    #[arg(long, value_name = "N", help_heading = PARAMS)]
    pub(crate) octaves: Option<u32>,
}

/// OpenVDB options of `upres run` (usable with the `vdb` feature, which is on by default).
#[derive(Args, Debug, Clone, Default)]
pub(crate) struct VdbRunArgs {
    /// Point grid read from .vdb inputs (default: the first PointDataGrid, usually `points`).
    #[arg(long, value_name = "NAME", help_heading = VDB)]
    pub(crate) points_grid: Option<String>,
    /// Output pattern for the surface as a narrow-band level set (.vdb, grid `surface`).
    #[arg(long, value_name = "PATTERN", help_heading = VDB)]
    pub(crate) levelset_out: Option<String>,
    /// Output pattern for a mesh of that level set (.obj or .ply).
    #[arg(long, value_name = "PATTERN", help_heading = VDB)]
    pub(crate) mesh_out: Option<String>,
    /// Colliders: a FloatGrid level set per frame ('col.$F4.vdb') or one static .vdb file
    /// (inside negative = solid); used with the parameter file's obstacles.
    #[arg(long, value_name = "PATTERN|FILE", help_heading = VDB)]
    pub(crate) colliders: Option<String>,
    /// Voxel size of the level set (default λf/2).
    #[arg(long, value_name = "LEN", help_heading = VDB)]
    pub(crate) voxel_size: Option<f32>,
    /// Narrow-band half-width in voxels (default 3).
    #[arg(long, value_name = "N", help_heading = VDB)]
    pub(crate) half_width: Option<f32>,
    /// Mesh adaptivity, 0 (uniform) to 1 (default 0).
    #[arg(long, value_name = "A", help_heading = VDB)]
    pub(crate) adaptivity: Option<f64>,
    /// Also write the coarse particles' surface (grid `coarse`, smoothed as an artist
    /// would: particle spheres of radius (r + R)/2 + λc/4, eroded by λc/4, one Gaussian
    /// pass) into the --levelset-out files, e.g. to compare in `upres preview`.
    #[arg(long, help_heading = VDB)]
    pub(crate) coarse_grid: bool,
    /// Keep the level set's specks and bubbles: inside components, and enclosed outside
    /// ones, smaller than half a coarse particle (a ball of radius λc/2), which are removed
    /// by default.
    #[arg(long, help_heading = VDB)]
    pub(crate) keep_specks: bool,
}

impl VdbRunArgs {
    /// True when any VDB option is given (they need the `vdb` feature).
    pub(crate) fn any(&self) -> bool {
        self.points_grid.is_some()
            || self.levelset_out.is_some()
            || self.mesh_out.is_some()
            || self.colliders.is_some()
            || self.voxel_size.is_some()
            || self.half_width.is_some()
            || self.adaptivity.is_some()
            || self.coarse_grid
            || self.keep_specks
    }
}

/// Arguments of `upres run`.
#[derive(Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("outputs").required(true).multiple(true)
    .args(["points_out", "levelset_out", "mesh_out"])))]
pub(crate) struct RunArgs {
    /// Coarse particle frames: PLY (x y z, optional vx vy vz, id) or VDB points (P, optional
    /// v, id), e.g. 'flip/p.$F4.ply'.
    #[arg(value_name = "INPUT_PATTERN", help_heading = IO)]
    pub(crate) input: String,
    /// Output pattern for the surface points (.ply, or .vdb: grid `points` with P, rest, N,
    /// wave, curvature, amp, id), formatted with the input's frame numbers.
    #[arg(long, short = 'o', value_name = "PATTERN", help_heading = IO)]
    pub(crate) points_out: Option<String>,
    /// Frames to process (default: every frame found, which must be consecutive).
    #[arg(long, short = 'f', value_name = "RANGE", help_heading = IO)]
    pub(crate) frames: Option<String>,
    /// Per-particle vertex property scaling the wave seeding (0 = no waves).
    #[arg(long, value_name = "NAME", help_heading = IO)]
    pub(crate) mask_attr: Option<String>,
    /// Multiplies the input velocities (default 1), e.g. by the Time Scale of a Blender bake.
    #[arg(long, value_name = "S", value_parser = positive_f32, help_heading = IO)]
    pub(crate) velocity_scale: Option<f32>,
    /// Save a checkpoint DIR/state.<frame>.upst after every frame (all are kept, one per
    /// frame, unless --keep-checkpoints).
    #[arg(long, value_name = "DIR", help_heading = EXEC)]
    pub(crate) state: Option<PathBuf>,
    /// Keep only the N newest checkpoints in --state DIR (older ones are removed as the run
    /// goes; default: every frame's).
    #[arg(long, value_name = "N", requires = "state",
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..),
          help_heading = EXEC)]
    pub(crate) keep_checkpoints: Option<usize>,
    /// Continue after the newest checkpoint in --state DIR whose frame's output exists;
    /// frames already done are skipped (starts from the first frame when there is none).
    #[arg(long, requires = "state", help_heading = EXEC)]
    pub(crate) resume: bool,
    /// Writes a per-frame quality report (JSON) to FILE and its summary to stderr: where the
    /// surface sits relative to the coarse particles, its spacing and its waves (see
    /// docs/qa.md).
    #[arg(long, value_name = "FILE", help_heading = EXEC)]
    pub(crate) report: Option<PathBuf>,
    /// Worker threads (default: RAYON_NUM_THREADS, else one per core).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..), help_heading = EXEC)]
    pub(crate) threads: Option<u16>,
    #[command(flatten)]
    pub(crate) vdb: VdbRunArgs,
    #[command(flatten)]
    pub(crate) params: ParamArgs,
}

/// A finite number > 0.
fn positive_f32(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("'{s}' is not a number > 0")),
    }
}

/// Benchmark scene sizes.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Size {
    /// ~50k coarse particles
    Small,
    /// ~400k coarse particles, ~66k surface points
    Medium,
    /// ~1.4M coarse particles, ~350k surface points
    Large,
}

/// Benchmark scenes.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Scene {
    /// A tank (walls as obstacles) with two balls falling into it; sized by --size.
    DoubleDrop,
    /// A kinematic pool with a falling drop (fixed size, ~19k particles).
    PoolAndDrop,
    /// A resting ball of liquid sized by --size (no obstacles).
    Ball,
}

/// Arguments of `upres bench`.
#[derive(Args, Debug, Clone)]
pub(crate) struct BenchArgs {
    /// Synthetic scene.
    #[arg(long, value_enum, default_value = "double-drop")]
    pub(crate) scene: Scene,
    /// Scene size.
    #[arg(long, value_enum, default_value = "small")]
    pub(crate) size: Size,
    /// Frames to run (the first one initializes and is reported separately).
    #[arg(long, value_name = "N", default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub(crate) frames: u32,
    /// Up-res factor λc/λf (default: 4 for small, 4.75 for medium, 7.25 for large, which
    /// give ~66k and ~350k surface points on double-drop).
    #[arg(long, value_name = "K")]
    pub(crate) upres_factor: Option<f32>,
    /// Also write the results as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub(crate) json: Option<PathBuf>,
    /// Also print the result as a Markdown table (header and one row: the mean of the frames
    /// after the first, the lowest run's with --repeat), as in docs/benchmarks.md.
    #[arg(long)]
    pub(crate) markdown: bool,
    /// Also time the level set of every frame: with the coarse particles closing it and the
    /// scene's walls cutting it, as `upres run --levelset-out` builds it, and from the surface
    /// points alone (columns "LS walls" and "LS points"; the peak memory then includes the
    /// level sets).
    #[arg(long)]
    pub(crate) surfacing: bool,
    /// Also run the first frame at λf and λf/√2 (twice the surface points) and print the
    /// cost ratio.
    #[arg(long)]
    pub(crate) compare_lambda: bool,
    /// Set any engine parameter (as for `run`), e.g. --set iterations=3.
    #[arg(long = "set", value_name = "KEY=VALUE", action = ArgAction::Append)]
    pub(crate) set: Vec<String>,
    /// Worker threads (default: RAYON_NUM_THREADS, else one per core).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    pub(crate) threads: Option<u16>,
    /// Run the frames N times, each time with a new engine (the same output), and report
    /// every run's mean beside the lowest and the median.
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub(crate) repeat: u32,
}

/// Builds the global rayon pool with `threads` workers (rayon itself honours
/// RAYON_NUM_THREADS when `None`).
pub(crate) fn init_threads(threads: Option<u16>) -> Result<(), CliError> {
    if let Some(n) = threads {
        if let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(n as usize)
            .build_global()
        {
            // Only fails when the global pool already exists.
            log::debug!("thread pool already initialized: {e}");
        }
    }
    log::info!("using {} worker threads", rayon::current_num_threads());
    Ok(())
}

/// Makes glibc's malloc give large freed blocks back to the system, with one arena.
///
/// Every frame allocates and frees arrays of tens of megabytes. glibc raises its mmap
/// threshold each time such a block is freed, after which big arrays come from the arena and
/// stay resident when freed, so the process would keep the worst frame's transient memory. A
/// fixed 128 KiB threshold keeps big arrays mapped and the resident size follows what is
/// live; lower thresholds fault more per-frame buffers in page by page and run slower.
///
/// One arena for all threads: with one per worker, a freed block is reused only by the
/// thread that made it, and which thread runs which part of a parallel loop changes between
/// runs, and so does the peak (small bench scene: 10.3–15.4 MB above startup, 9.0–9.9 MB with
/// one arena). The engine allocates per task, not per element, so the
/// shared arena's lock is not contended.
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator tunables; it is called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1024 * 1024);
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

/// Raises the allocator's thresholds for frames of `particles` coarse particles, once the
/// first frame is known: blocks below `2 B × particles` (128 KiB to 4 MiB) come from the
/// arena, and up to `16 B × particles` (1 to 64 MiB) of free memory stays at its top. Small
/// scenes keep the start settings of [`tune_allocator`], which hold their memory budget; on
/// larger ones every buffer between 128 KiB and a few MiB would otherwise be mapped, faulted
/// in page by page and unmapped (a cross-core TLB flush) each frame (medium bench scene: page
/// faults per 6-frame run ~285k → ~94k). The price is the arena's holes, within the budget.
pub(crate) fn tune_allocator_for(particles: usize) {
    let mmap = (2 * particles).clamp(128 << 10, 4 << 20);
    let trim = (16 * particles).clamp(1 << 20, 64 << 20);
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator tunables (it takes the arena's lock; MT-safe).
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, mmap as i32);
        libc::mallopt(libc::M_TRIM_THRESHOLD, trim as i32);
    }
    log::debug!(
        "allocator: blocks from {} KiB mapped, {} KiB kept free at the top ({particles} coarse particles)",
        mmap >> 10,
        trim >> 10
    );
}

/// Entry point of the binary: parses `std::env::args`, runs, returns the exit code.
pub(crate) fn main() -> ExitCode {
    tune_allocator();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // Help and version go to stdout with code 0, usage errors to stderr with code 2.
            let _ = e.print();
            return ExitCode::from(e.exit_code().clamp(0, 255) as u8);
        }
    };
    logging::init(cli.verbose, cli.quiet);
    #[cfg(feature = "vdb")]
    if let Command::VdbWorker { job } = &cli.command {
        return crate::vdb::child::worker_main(job);
    }
    log::info!(
        "upres {} ({})",
        env!("CARGO_PKG_VERSION"),
        std::env::args().collect::<Vec<_>>().join(" ")
    );
    let result = error::catch_internal(|| match &cli.command {
        Command::Run(a) => run::run(a, cli.quiet).map(|_| ()),
        #[cfg(feature = "vdb")]
        Command::Demo(a) => demo::demo(a, cli.quiet).map(|_| ()),
        Command::Bench(a) => bench::bench(a),
        #[cfg(feature = "vdb")]
        Command::Surface(a) => surface::surface(a, cli.quiet),
        #[cfg(feature = "vdb")]
        Command::Info(a) => info::info(a),
        #[cfg(feature = "vdb")]
        Command::Preview(a) => preview::preview(a, cli.quiet),
        #[cfg(feature = "vdb")]
        Command::Convert(a) => convert::convert(a, cli.quiet),
        #[cfg(feature = "vdb")]
        Command::VdbWorker { .. } => Ok(()), // dispatched above
        #[cfg(all(feature = "vdb", feature = "test-hooks"))]
        Command::VdbFixture(a) => vdb_fixture::fixture(a),
    });
    logging::clear_progress();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if matches!(e.exit, Exit::Interrupted | Exit::Terminated) => {
            eprintln!("upres: {}", e.message());
            ExitCode::from(e.exit as u8)
        }
        Err(e) => {
            eprintln!("error: {}", e.message());
            if e.exit == Exit::Software {
                eprintln!("(exit code 70: internal error; please report this with the command line and the log)");
            }
            ExitCode::from(e.exit as u8)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn clap_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn parses_a_full_run_command_line() {
        let c = Cli::try_parse_from([
            "upres",
            "-vv",
            "run",
            "in.$F4.ply",
            "--points-out",
            "out.$F4.ply",
            "--frames",
            "1-10",
            "--lambda-c",
            "0.1",
            "--upres-factor",
            "3",
            "--set",
            "wave_speed=4",
            "--set",
            "octaves=3",
            "--state",
            "ck",
            "--resume",
            "--threads",
            "2",
        ])
        .unwrap();
        assert_eq!(c.verbose, 2);
        let Command::Run(r) = c.command else {
            panic!("not run")
        };
        assert_eq!(r.params.set.len(), 2);
        assert_eq!(r.params.upres_factor, Some(3.0));
        assert_eq!(r.threads, Some(2));
        assert!(r.resume);
    }

    #[test]
    fn usage_errors() {
        use clap::error::ErrorKind;
        let bad: &[&[&str]] = &[
            &["upres", "run", "in.$F.ply"],                      // no output
            &["upres", "run", "a.$F", "-o", "b.$F", "--resume"], // resume without state
            &["upres", "run", "a.$F", "-o", "b.$F", "--threads", "0"],
            &[
                "upres",
                "run",
                "a.$F",
                "-o",
                "b.$F",
                "--lambda-f",
                "1",
                "--upres-factor",
                "2",
            ],
            &["upres", "-q", "-v", "bench"],
            &["upres", "bench", "--size", "huge"],
        ];
        for args in bad {
            let e = Cli::try_parse_from(*args).unwrap_err();
            assert_ne!(e.kind(), ErrorKind::DisplayHelp, "{args:?}");
            assert_eq!(e.exit_code(), 2, "{args:?}");
        }
        let e = Cli::try_parse_from(["upres", "--help"]).unwrap_err();
        assert_eq!(e.exit_code(), 0);
        assert!(e.to_string().contains("Exit codes"));
    }

    #[test]
    fn dedicated_flags_state_the_engine_defaults() {
        let p = upres::Params::default();
        let expected: [(&str, String); 7] = [
            ("upres_factor", upres::DEFAULT_UPRES_FACTOR.to_string()),
            ("fps", p.fps.to_string()),
            ("iterations", p.iterations.to_string()),
            ("iterations_first", p.iterations_first.to_string()),
            ("wave_speed", p.wave_speed.to_string()),
            ("amplitude", p.seed_amplitude.to_string()),
            ("octaves", p.octaves.to_string()),
        ];
        let cmd = Cli::command();
        let run = cmd.find_subcommand("run").expect("run subcommand");
        for (id, value) in expected {
            let arg = run
                .get_arguments()
                .find(|a| a.get_id() == id)
                .unwrap_or_else(|| panic!("no --{id}"));
            let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
            assert!(
                help.contains(&format!("default {value})")),
                "--{id}: help {help:?} does not state the default {value}"
            );
        }
    }
}
