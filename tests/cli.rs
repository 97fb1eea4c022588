//! The `upres` binary end to end, on tiny generated PLY sequences in temporary directories.

mod common;

use common::{ball_frame, code, s, stderr, upres, upres_env, write_frames, FAST};
use std::collections::HashSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Output;
use upres::io::ply::{read_surface_ply, write_coarse_ply};
use upres::Vec3;

/// `upres run IN OUT FAST... extra...`
fn run(input: &Path, out: &Path, extra: &[&str]) -> Output {
    let (i, o) = (s(input), s(out));
    let mut args = vec!["run", &i, "--points-out", &o];
    args.extend_from_slice(FAST);
    args.extend_from_slice(extra);
    upres(&args)
}

fn out_file(dir: &Path, f: i64) -> PathBuf {
    dir.join(format!("out.{f:04}.ply"))
}

#[test]
fn normal_run_writes_readable_frames_with_stable_ids() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2, 3]);
    let o = run(
        &d.path().join("in.$F4.ply"),
        &d.path().join("out.$F4.ply"),
        &["-v"],
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let err = stderr(&o);
    // One greppable summary line per frame, and the final summary.
    for f in 1..=3 {
        assert!(
            err.contains(&format!("frame {f}: ")) && err.contains(" surface points in "),
            "{err}"
        );
    }
    assert!(err.contains("upres: 3 frames (1-3)"), "{err}");
    let frames: Vec<_> = (1..=3)
        .map(|f| read_surface_ply(&out_file(d.path(), f)).unwrap())
        .collect();
    for s in &frames {
        assert!(s.len() > 100, "{} points", s.len());
        assert!(s.positions.iter().all(|p| p.iter().all(|v| v.is_finite())));
    }
    // Ids: unique in every frame; a point keeps its id from frame to frame and moves with
    // the liquid (0.1 λc along x per frame); points new in a frame get ids never used before.
    let mut used: HashSet<u64> = HashSet::new();
    for (k, s) in frames.iter().enumerate() {
        let unique: HashSet<u64> = s.ids.iter().copied().collect();
        assert_eq!(unique.len(), s.len(), "frame {}: repeated ids", k + 1);
        if k > 0 {
            let before: std::collections::HashMap<u64, Vec3> = frames[k - 1]
                .ids
                .iter()
                .copied()
                .zip(frames[k - 1].rest.iter().copied())
                .collect();
            let mut kept = 0;
            let mut worst = 0.0f32;
            for (id, x) in s.ids.iter().zip(&s.rest) {
                if let Some(y) = before.get(id) {
                    kept += 1;
                    worst = worst.max((x - y - Vec3::new(0.1, 0.0, 0.0)).norm());
                } else {
                    assert!(!used.contains(id), "frame {}: id {id} reused", k + 1);
                }
            }
            assert!(
                kept as f64 > 0.95 * s.len() as f64,
                "{kept} of {} ids kept",
                s.len()
            );
            assert!(
                worst < 0.1,
                "frame {}: a kept id moved {worst} λc off",
                k + 1
            );
        }
        used.extend(s.ids.iter().copied());
    }
    // Nothing but the outputs and inputs (no temporary files left).
    let names: Vec<String> = fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
    assert_eq!(names.len(), 6, "{names:?}");
}

/// `--report` writes one entry per frame with the QA measures, and the summary to stderr.
#[test]
fn report_lists_every_frame_and_summarizes_it() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2, 3]);
    let report = d.path().join("qa.json");
    let o = run(
        &d.path().join("in.$F4.ply"),
        &d.path().join("out.$F4.ply"),
        &["--report", &s(&report)],
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let doc: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&report).unwrap()).unwrap();
    let frames = doc["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f["frame"], k as i64 + 1);
        assert!(f["points"].as_u64().unwrap() > 0, "{f}");
        // The resting ball's points sit in the band, off the particles.
        let median = f["coarse_distance"]["p50"].as_f64().unwrap();
        assert!(
            median > 0.4 && median < 1.5,
            "frame {}: median {median}",
            k + 1
        );
        for key in ["phi", "wave_rms", "at_wave_clamp", "spacing_cv", "seeded"] {
            assert!(f.get(key).is_some(), "{key} missing in {f}");
        }
    }
    let err = stderr(&o);
    assert!(
        err.contains("QA: distance to the coarse particles: median")
            && err.contains("QA: waves: RMS |d|"),
        "{err}"
    );
}

#[test]
fn frame_patterns_and_subranges() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2, 3, 4, 5]);
    for (k, (inp, out, expect)) in [
        ("in.$F4.ply", "a.####.ply", "a.0002.ply"),
        ("in.####.ply", "b.%04d.ply", "b.0002.ply"),
        ("in.%04d.ply", "c.$F.ply", "c.2.ply"),
        ("in.${F4}.ply", "d.${F}x.ply", "d.2x.ply"),
    ]
    .into_iter()
    .enumerate()
    {
        let o = run(
            &d.path().join(inp),
            &d.path().join(out),
            &["--frames", "2-3"],
        );
        assert_eq!(code(&o), 0, "{inp} -> {out}: {}", stderr(&o));
        assert!(d.path().join(expect).is_file(), "{inp} -> {out}");
        let third = expect.replace('2', "3");
        assert!(d.path().join(&third).is_file(), "{third}");
        for other in ["1", "4", "5"] {
            let p = d.path().join(expect.replace('2', other));
            assert!(!p.exists(), "case {k}: {} must not exist", p.display());
        }
    }
    // A stepped range: every second frame (the engine steps 2 frame times).
    let o = run(
        &d.path().join("in.$F4.ply"),
        &d.path().join("e.$F4.ply"),
        &["--frames", "1-5x2"],
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for f in [1, 3, 5] {
        assert!(d.path().join(format!("e.{f:04}.ply")).is_file());
    }
    assert!(!d.path().join("e.0002.ply").exists());
}

#[test]
fn missing_inputs_exit_66() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2, 4]);
    let inp = d.path().join("in.$F4.ply");
    let out = d.path().join("out.$F4.ply");
    for extra in [&[][..], &["--frames", "1-4"][..]] {
        let o = run(&inp, &out, extra);
        assert_eq!(code(&o), 66, "{}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("frame 3") && e.contains("in.0003.ply") && e.contains("temporal"),
            "{e}"
        );
        assert!(!out_file(d.path(), 1).exists(), "nothing is processed");
    }
    // Frames outside what exists.
    let o = run(&inp, &out, &["--frames", "4-6"]);
    assert_eq!(code(&o), 66);
    assert!(stderr(&o).contains("frame 5"), "{}", stderr(&o));
    // No file matches at all.
    let o = run(&d.path().join("nothing.$F4.ply"), &out, &[]);
    assert_eq!(code(&o), 66);
    assert!(stderr(&o).contains("nothing.$F4.ply"), "{}", stderr(&o));
    // Missing parameter file.
    let o = run(&inp, &out, &["--params", "/nonexistent/p.toml"]);
    assert_eq!(code(&o), 66);
    assert!(stderr(&o).contains("p.toml"));
}

/// A binary little-endian PLY header for `n` vertices with float properties `props`.
fn header(n: usize, props: &[&str]) -> Vec<u8> {
    let mut h = format!("ply\nformat binary_little_endian 1.0\nelement vertex {n}\n");
    for p in props {
        h.push_str(&format!("property float {p}\n"));
    }
    h.push_str("end_header\n");
    h.into_bytes()
}

#[test]
fn bad_input_frames_exit_65_naming_file_and_frame() {
    type Maker = Box<dyn Fn(&Path)>;
    let cases: Vec<(&str, Maker, &str)> = vec![
        (
            "no x/y/z",
            Box::new(|p| {
                let mut b = header(3, &["a", "b", "c"]);
                b.extend(std::iter::repeat_n(0u8, 3 * 12));
                fs::write(p, b).unwrap();
            }),
            "property 'x'",
        ),
        (
            "truncated",
            Box::new(|p| {
                write_coarse_ply(p, &ball_frame(2)).unwrap();
                let b = fs::read(p).unwrap();
                fs::write(p, &b[..b.len() / 2]).unwrap();
            }),
            "invalid PLY",
        ),
        (
            "NaN position",
            Box::new(|p| {
                let mut c = ball_frame(2);
                c.positions[7].y = f32::NAN;
                write_coarse_ply(p, &c).unwrap();
            }),
            "non-finite position",
        ),
        (
            "infinite position",
            Box::new(|p| {
                let mut c = ball_frame(2);
                c.positions[3].z = f32::NEG_INFINITY;
                write_coarse_ply(p, &c).unwrap();
            }),
            "non-finite position",
        ),
        (
            "empty frame",
            Box::new(|p| {
                fs::write(p, header(0, &["x", "y", "z"])).unwrap();
            }),
            "no particles",
        ),
        (
            "duplicate ids",
            Box::new(|p| {
                let mut c = ball_frame(2);
                let ids = c.ids.as_mut().unwrap();
                ids[5] = ids[9];
                write_coarse_ply(p, &c).unwrap();
            }),
            "duplicate particle id",
        ),
    ];
    for (what, make, needle) in cases {
        let d = tempfile::tempdir().unwrap();
        write_frames(d.path(), &[1, 3]);
        make(&d.path().join("in.0002.ply"));
        let o = run(
            &d.path().join("in.$F4.ply"),
            &d.path().join("out.$F4.ply"),
            &[],
        );
        let e = stderr(&o);
        assert_eq!(code(&o), 65, "{what}: {e}");
        assert!(
            e.contains("in.0002.ply") && e.contains("frame 2") && e.contains(needle),
            "{what}: {e}"
        );
        assert!(!e.contains("panick"), "{what}: {e}");
        assert!(out_file(d.path(), 1).is_file(), "{what}: frame 1 was fine");
        assert!(
            !out_file(d.path(), 2).exists(),
            "{what}: no output for frame 2"
        );
        assert!(!out_file(d.path(), 3).exists(), "{what}");
        let stray: Vec<_> = fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with('.'))
            .collect();
        assert!(stray.is_empty(), "{what}: {stray:?}");
    }
}

#[test]
fn empty_first_frame_without_lambda_c_is_bad_input() {
    let d = tempfile::tempdir().unwrap();
    fs::write(d.path().join("in.0001.ply"), header(0, &["x", "y", "z"])).unwrap();
    let o = upres(&[
        "run",
        &s(&d.path().join("in.$F4.ply")),
        "-o",
        &s(&d.path().join("out.$F4.ply")),
    ]);
    assert_eq!(code(&o), 65, "{}", stderr(&o));
    assert!(stderr(&o).contains("frame 1") && stderr(&o).contains("in.0001.ply"));
}

#[test]
fn bad_parameters_exit_64_naming_the_parameter() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2]);
    let inp = s(&d.path().join("in.$F4.ply"));
    let out = s(&d.path().join("out.$F4.ply"));
    let cases: &[(&[&str], &str)] = &[
        (
            &["--lambda-c", "1", "--upres-factor", "0.5"],
            "upres_factor",
        ),
        (&["--lambda-c", "1", "--set", "iterations=0"], "iterations"),
        (&["--lambda-c", "1", "--set", "no_such=1"], "no_such"),
        (&["--lambda-c", "0"], "lambda_c"),
        (&["--lambda-c", "1", "--set", "octaves=many"], "octaves"),
        (&["--lambda-c", "1", "--frames", "5-1"], "5-1"),
        (&["--lambda-c", "1", "--fps=-24"], "fps"),
    ];
    for (extra, name) in cases {
        let mut args = vec!["run", &inp, "-o", &out];
        args.extend_from_slice(extra);
        let o = upres(&args);
        let e = stderr(&o);
        assert_eq!(code(&o), 64, "{extra:?}: {e}");
        assert!(e.contains(name), "{extra:?}: {e}");
        assert!(!out_file(d.path(), 1).exists(), "{extra:?}");
    }
    // The unknown-key message lists the valid keys.
    let o = upres(&["run", &inp, "-o", &out, "--set", "no_such=1"]);
    assert!(stderr(&o).contains("wave_speed"), "{}", stderr(&o));
    // Clap's own usage errors are 2.
    let o = upres(&["run", &inp]);
    assert_eq!(code(&o), 2);
    let o = upres(&["run", &inp, "-o", &out, "--threads", "0"]);
    assert_eq!(code(&o), 2);
}

#[test]
fn parameter_file_and_flag_overrides() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2]);
    let pf = d.path().join("p.toml");
    fs::write(
        &pf,
        "lambda_c = 1.0\nlambda_f = 0.5\niterations_first = 10\niterations = 40\n",
    )
    .unwrap();
    let o = upres(&[
        "run",
        &s(&d.path().join("in.$F4.ply")),
        "-o",
        &s(&d.path().join("out.$F4.ply")),
        "--params",
        &s(&pf),
        "--upres-factor",
        "3",
        "--set",
        "iterations=2",
        "-vv",
    ]);
    let e = stderr(&o);
    assert_eq!(code(&o), 0, "{e}");
    assert!(e.contains("up-res factor 3.000"), "{e}");
    assert!(e.contains("\"iterations\":2"), "{e}");
    assert!(e.contains("frame 2: 2 iterations"), "{e}");
    // A broken parameter file is a parameter error naming the key.
    fs::write(&pf, "lambda_c = 1.0\nno_such_knob = 1\n").unwrap();
    let o = upres(&[
        "run",
        &s(&d.path().join("in.$F4.ply")),
        "-o",
        &s(&d.path().join("x.$F4.ply")),
        "--params",
        &s(&pf),
    ]);
    assert_eq!(code(&o), 64);
    assert!(stderr(&o).contains("no_such_knob"), "{}", stderr(&o));
}

#[test]
fn output_equal_to_input_is_refused() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2]);
    let before = fs::read(d.path().join("in.0001.ply")).unwrap();
    let inp = d.path().join("in.$F4.ply");
    for out in [
        d.path().join("in.$F4.ply"),
        d.path().join(".").join("in.####.ply"),
    ] {
        let o = run(&inp, &out, &[]);
        let e = stderr(&o);
        assert_eq!(code(&o), 64, "{e}");
        assert!(e.contains("refusing") && e.contains("in.0001.ply"), "{e}");
        assert_eq!(fs::read(d.path().join("in.0001.ply")).unwrap(), before);
    }
    let names: Vec<_> = fs::read_dir(d.path()).unwrap().collect();
    assert_eq!(names.len(), 2);
}

#[test]
fn resume_continues_bit_identically() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2, 3, 4]);
    let inp = d.path().join("in.$F4.ply");
    let full = d.path().join("full");
    let part = d.path().join("part");
    let ck = d.path().join("ck");
    let o = run(&inp, &full.join("out.$F4.ply"), &["--frames", "1-4"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // A run stopped after frame 2 ...
    let o = run(
        &inp,
        &part.join("out.$F4.ply"),
        &["--frames", "1-2", "--state", &s(&ck)],
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(ck.join("state.000002.upst").is_file());
    let t2 = fs::metadata(out_file(&part, 2))
        .unwrap()
        .modified()
        .unwrap();
    // ... resumed over 1-4.
    let o = run(
        &inp,
        &part.join("out.$F4.ply"),
        &["--frames", "1-4", "--state", &s(&ck), "--resume", "-v"],
    );
    let e = stderr(&o);
    assert_eq!(code(&o), 0, "{e}");
    assert!(e.contains("resuming after frame 2"), "{e}");
    assert!(!e.contains("frame 1: "), "frame 1 must be skipped: {e}");
    assert_eq!(
        fs::metadata(out_file(&part, 2))
            .unwrap()
            .modified()
            .unwrap(),
        t2,
        "frame 2 is not redone"
    );
    for f in 1..=4 {
        assert_eq!(
            fs::read(out_file(&full, f)).unwrap(),
            fs::read(out_file(&part, f)).unwrap(),
            "frame {f} differs after resume"
        );
    }
    // One checkpoint per frame.
    let checkpoints = |dir: &Path| {
        let mut cks: Vec<_> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        cks.sort();
        cks
    };
    assert_eq!(
        checkpoints(&ck),
        (1..=4)
            .map(|f| format!("state.{f:06}.upst"))
            .collect::<Vec<_>>()
    );
    // --keep-checkpoints 2: only the newest two.
    let ck2 = d.path().join("ck2");
    let o = run(
        &inp,
        &d.path().join("kept").join("out.$F4.ply"),
        &[
            "--frames",
            "1-4",
            "--state",
            &s(&ck2),
            "--keep-checkpoints",
            "2",
        ],
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(
        checkpoints(&ck2),
        vec!["state.000003.upst", "state.000004.upst"]
    );
    // Everything done: a second resume does nothing.
    let o = run(
        &inp,
        &part.join("out.$F4.ply"),
        &["--frames", "1-4", "--state", &s(&ck), "--resume"],
    );
    assert_eq!(code(&o), 0);
    assert!(stderr(&o).contains("nothing to do"), "{}", stderr(&o));
    // Resuming with other parameters is refused, naming the parameter.
    let o = run(
        &inp,
        &part.join("out.$F4.ply"),
        &[
            "--frames",
            "1-5",
            "--state",
            &s(&ck),
            "--resume",
            "--wave-speed",
            "3",
        ],
    );
    assert_eq!(code(&o), 66, "frame 5 is missing: {}", stderr(&o));
    let o = run(
        &inp,
        &part.join("out.$F4.ply"),
        &[
            "--frames",
            "1-4",
            "--state",
            &s(&ck),
            "--resume",
            "--wave-speed",
            "3",
        ],
    );
    assert_eq!(code(&o), 64, "{}", stderr(&o));
    assert!(stderr(&o).contains("wave_speed"), "{}", stderr(&o));
}

#[test]
fn thread_count_does_not_change_the_output() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2, 3]);
    let inp = d.path().join("in.$F4.ply");
    for t in ["1", "2"] {
        let o = run(
            &inp,
            &d.path().join(format!("t{t}")).join("out.$F4.ply"),
            &["--threads", t],
        );
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    }
    // The same through RAYON_NUM_THREADS (no --threads): the pool follows the variable.
    for t in ["1", "2"] {
        let out = d.path().join(format!("env{t}")).join("out.$F4.ply");
        let (i, o) = (s(&inp), s(&out));
        let mut args = vec!["-v", "run", &i, "--points-out", &o];
        args.extend_from_slice(FAST);
        let o = upres_env(&args, &[("RAYON_NUM_THREADS", t)]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let want = format!("using {t} worker threads");
        assert!(stderr(&o).contains(&want), "{}", stderr(&o));
    }
    for f in 1..=3 {
        let t1 = fs::read(out_file(&d.path().join("t1"), f)).unwrap();
        for other in ["t2", "env1", "env2"] {
            assert!(
                t1 == fs::read(out_file(&d.path().join(other), f)).unwrap(),
                "frame {f}: {other} differs from --threads 1"
            );
        }
    }
}

#[test]
fn lambda_c_is_estimated_when_omitted() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1, 2]);
    let o = upres(&[
        "run",
        &s(&d.path().join("in.$F4.ply")),
        "-o",
        &s(&d.path().join("out.$F4.ply")),
        "--upres-factor",
        "3",
        "--set",
        "iterations_first=10",
    ]);
    let e = stderr(&o);
    assert_eq!(code(&o), 0, "{e}");
    assert!(e.contains("estimated lambda_c = "), "{e}");
    assert!(e.contains("median particle spacing"), "{e}");
    let v: f32 = e
        .split("estimated lambda_c = ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((0.8..1.1).contains(&v), "estimate {v} for λc = 1");
    assert!(out_file(d.path(), 2).is_file());
}

#[test]
fn help_documents_exit_codes() {
    let o = upres(&["--help"]);
    assert_eq!(code(&o), 0);
    let h = String::from_utf8_lossy(&o.stdout);
    for c in ["64", "65", "66", "70", "73", "74"] {
        assert!(h.contains(c), "{h}");
    }
    let o = upres(&["run", "--help"]);
    assert_eq!(code(&o), 0);
    assert!(String::from_utf8_lossy(&o.stdout).contains("--set"));
}

#[test]
fn unwritable_output_exits_73() {
    let d = tempfile::tempdir().unwrap();
    write_frames(d.path(), &[1]);
    // A regular file where the output directory should be.
    fs::write(d.path().join("blocker"), b"x").unwrap();
    let o = run(
        &d.path().join("in.$F4.ply"),
        &d.path().join("blocker").join("out.$F4.ply"),
        &[],
    );
    assert_eq!(code(&o), 73, "{}", stderr(&o));
    assert!(stderr(&o).contains("frame 1"), "{}", stderr(&o));
}

// ------------------------------------------------------------------ the parameter table

/// The unit column of the parameter table, from a field's type and doc comment.
fn unit_of(ty: &str, doc: &str) -> &'static str {
    if ty == "bool" {
        "true/false"
    } else if doc.contains("Frames per second") {
        "frames/s"
    } else if doc.contains("× λc per second") {
        "× λc / s"
    } else if doc.contains("(× λc") {
        "× λc"
    } else if doc.contains("(× λf") {
        "× λf"
    } else if doc.contains("(× R") {
        "× outer_radius"
    } else if doc.contains("world units") {
        "world units"
    } else if doc.contains("(1/s)") || doc.contains("per second") {
        "1/s"
    } else if ty == "u32" {
        "count"
    } else if ty.starts_with("Vec<") {
        "list"
    } else {
        "absolute"
    }
}

/// The parameter table generated from `src/params.rs` (doc comments and `Default`).
fn parameter_table() -> String {
    let src = include_str!("../src/params.rs");
    let start = src.find("pub struct Params {").unwrap();
    let end = src[start..].find("\n}\n").unwrap() + start;
    let dstart = src.find("impl Default for Params").unwrap();
    let dend = src[dstart..].find("\n}\n").unwrap() + dstart;
    let defaults = &src[dstart..dend];
    let mut out =
        String::from("| parameter | meaning | default | unit |\n| --- | --- | --- | --- |\n");
    let mut doc: Vec<&str> = Vec::new();
    for line in src[start..end].lines().skip(1) {
        let l = line.trim();
        if let Some(d) = l.strip_prefix("///") {
            doc.push(d.trim());
        } else if let Some(f) = l.strip_prefix("pub ") {
            let (name, ty) = f.trim_end_matches(',').split_once(": ").unwrap();
            let text = doc.join(" ");
            let default = defaults
                .lines()
                .find_map(|d| d.trim().strip_prefix(&format!("{name}: ")))
                .map(|d| d.trim_end_matches(','))
                .unwrap_or("?");
            let default = match default {
                "None" => "unset".to_string(),
                "Vec::new()" => "none".to_string(),
                "0.0" if name == "lambda_c" => "required (estimated when absent)".to_string(),
                d => format!("`{d}`"),
            };
            out.push_str(&format!(
                "| `{name}` | {} | {default} | {} |\n",
                text.replace('|', "\\|"),
                unit_of(ty, &text)
            ));
            doc.clear();
        } else if l.is_empty() {
            doc.clear();
        }
    }
    out
}

/// docs/parameters.md's table must match src/params.rs. To regenerate it:
/// `UPRES_UPDATE_PARAMS=1 cargo test --test cli parameter_table`.
#[test]
fn parameter_table_is_current() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/parameters.md");
    let doc = fs::read_to_string(&path).unwrap();
    let (begin, end) = ("<!-- params:begin -->\n", "<!-- params:end -->");
    let a = doc
        .find(begin)
        .expect("docs/parameters.md lacks the params:begin marker")
        + begin.len();
    let b = doc
        .find(end)
        .expect("docs/parameters.md lacks the params:end marker");
    let want = parameter_table();
    if doc[a..b] != want {
        if std::env::var_os("UPRES_UPDATE_PARAMS").is_some() {
            let new = format!("{}{want}{}", &doc[..a], &doc[b..]);
            fs::write(&path, new).unwrap();
        } else {
            panic!(
                "docs/parameters.md's table is out of date with src/params.rs; regenerate it \
                 with: UPRES_UPDATE_PARAMS=1 cargo test --test cli parameter_table"
            );
        }
    }
}

/// `upres bench` runs a scene (twice, `--repeat 2`) and writes its report: per-frame stage
/// seconds, every run's mean with the lowest and the median, memory against the budget, the
/// machine and compute references before and after the frames, and the Markdown table
/// (no timing asserted).
/// `upres bench` of two short frames of `scene` (few iterations) with `extra` options, its
/// JSON report and `--markdown`: the output, the report and the table's lines (checked to be
/// a header, its separator and one row).
fn bench(scene: &str, extra: &[&str]) -> (Output, serde_json::Value, Vec<String>) {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let mut args = vec![
        "bench",
        "--scene",
        scene,
        "--frames",
        "2",
        "--set",
        "iterations_first=4",
        "--set",
        "iterations=2",
        "-q",
        "--markdown",
    ];
    args.extend_from_slice(extra);
    let json_arg = s(&json);
    args.extend(["--json", &json_arg]);
    let o = upres(&args);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let doc = serde_json::from_str(&fs::read_to_string(&json).unwrap()).unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let table: Vec<String> = out
        .lines()
        .filter(|l| l.starts_with('|'))
        .map(str::to_string)
        .collect();
    assert_eq!(table.len(), 3, "{out}");
    (o, doc, table)
}

#[test]
fn bench_writes_its_report() {
    let (o, doc, table) = bench("ball", &["--repeat", "2"]);
    // --markdown: a header, its separator and the lowest run's row, with as many cells.
    let out = String::from_utf8_lossy(&o.stdout);
    let cells = |l: &str| l.split(" | ").count();
    assert!(table.iter().all(|l| cells(l) == cells(&table[0])), "{out}");
    let row: Vec<&str> = table[2]
        .trim_matches('|')
        .split('|')
        .map(str::trim)
        .collect();
    assert_eq!(&row[..2], ["ball", "small"], "{out}");
    let lowest = &doc["repeats"]["lowest"];
    assert_eq!(row[4], lowest["surface_points"].to_string(), "{out}");
    assert_eq!(
        row[11],
        format!("{:.3}", lowest["total"].as_f64().unwrap()),
        "{out}"
    );
    // Two runs of the same frames: the same surfaces, the lowest mean one of theirs.
    let rep = &doc["repeats"];
    let means = rep["means"].as_array().unwrap();
    assert_eq!(means.len(), 2, "{rep}");
    assert_eq!(
        means[0]["surface_points"], means[1]["surface_points"],
        "{rep}"
    );
    let lowest = rep["lowest"]["total"].as_f64().unwrap();
    let totals: Vec<f64> = means.iter().map(|m| m["total"].as_f64().unwrap()).collect();
    assert!(
        totals.contains(&lowest) && totals.iter().all(|&t| lowest <= t),
        "{rep}"
    );
    assert!(
        totals.contains(&rep["median_total"].as_f64().unwrap()),
        "{rep}"
    );
    let frames = doc["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    for f in frames {
        assert!(f["surface_points"].as_u64().unwrap() > 1000, "{f}");
        assert!(f["total"].as_f64().unwrap() > 0.0, "{f}");
    }
    assert!(doc["memory_budget_mb"].as_f64().unwrap() > 0.0);
    // The budget's figure is the first run's peak; the peak after both is never lower.
    let peak = doc["peak_memory_mb"].as_f64().unwrap();
    assert!(peak > 0.0 && doc["peak_memory_all_runs_mb"].as_f64().unwrap() >= peak);
    for key in ["machine_reference_ms", "compute_reference_ms"] {
        let reference = doc[key].as_array().unwrap();
        assert_eq!(reference.len(), 2, "{key}");
        for r in reference {
            assert!(r.as_f64().unwrap() > 0.0, "{key}: {reference:?}");
        }
    }
}

/// `upres bench --surfacing` times each frame's level set with the walls and from the points
/// alone, in the frame lines, the JSON and two more Markdown columns (no timing asserted).
#[test]
fn bench_surfacing_adds_the_level_set_columns() {
    let (o, doc, table) = bench("pool-and-drop", &["--surfacing"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        table[0].ends_with("| level set with walls | level set of the points |"),
        "{out}"
    );
    let row: Vec<f64> = table[2]
        .trim_matches('|')
        .split('|')
        .rev()
        .take(2)
        .map(|c| c.trim().parse().unwrap())
        .collect();
    assert!(row.iter().all(|&t| t > 0.0), "{out}");
    let frames = doc["frames"].as_array().expect("frames");
    assert!(
        frames
            .iter()
            .all(|f| f["levelset_with_walls"].as_f64().unwrap() > 0.0),
        "{doc}"
    );
}
