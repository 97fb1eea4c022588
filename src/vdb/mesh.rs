//! Mesh output (`--mesh-out x.obj|ply`): Wavefront OBJ (text) or binary little-endian PLY,
//! written atomically. Faces keep OpenVDB's triangles and quads; vertex normals (OBJ `vn`
//! with `f v//vn`, PLY `nx ny nz`) come from the level set's gradient.

use super::shim::Mesh;
use std::io::Write;
use std::path::Path;
use upres::io::atomic::write_atomic;
use upres::io::IoError;

/// Mesh file formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum MeshFormat {
    /// Wavefront OBJ.
    Obj,
    /// Binary PLY.
    Ply,
}

impl MeshFormat {
    /// The format of a path by its extension (`.obj` / `.ply`, case-insensitive).
    pub(crate) fn of(path: &Path) -> Option<MeshFormat> {
        let e = path.extension()?.to_str()?.to_ascii_lowercase();
        match e.as_str() {
            "obj" => Some(MeshFormat::Obj),
            "ply" => Some(MeshFormat::Ply),
            _ => None,
        }
    }
}

fn werr(path: &Path, e: std::io::Error) -> IoError {
    IoError::os(path, "write the temporary output file", e)
}

/// Writes `mesh` to `path` in the format of its extension.
pub(crate) fn write_mesh(path: &Path, mesh: &Mesh) -> Result<(), IoError> {
    let format = MeshFormat::of(path)
        .ok_or_else(|| IoError::data(path, "mesh output must end in .obj or .ply"))?;
    let n = mesh.positions.len() as u64;
    if mesh
        .tris
        .iter()
        .flatten()
        .chain(mesh.quads.iter().flatten())
        .any(|&i| i as u64 >= n)
    {
        return Err(IoError::data(path, "a face refers to a missing vertex"));
    }
    if !mesh.normals.is_empty() && mesh.normals.len() != mesh.positions.len() {
        return Err(IoError::data(
            path,
            format!(
                "{} normals for {} vertices",
                mesh.normals.len(),
                mesh.positions.len()
            ),
        ));
    }
    write_atomic(path, |w| match format {
        MeshFormat::Obj => write_obj(w, mesh).map_err(|e| werr(path, e)),
        MeshFormat::Ply => write_ply(w, mesh).map_err(|e| werr(path, e)),
    })
}

fn write_obj<W: Write>(w: &mut W, m: &Mesh) -> std::io::Result<()> {
    writeln!(
        w,
        "# upres {}: {} vertices, {} triangles, {} quads",
        env!("CARGO_PKG_VERSION"),
        m.positions.len(),
        m.tris.len(),
        m.quads.len()
    )?;
    for p in &m.positions {
        writeln!(w, "v {} {} {}", p[0], p[1], p[2])?;
    }
    for n in &m.normals {
        writeln!(w, "vn {} {} {}", n[0], n[1], n[2])?;
    }
    // Vertex k has normal k: `f a//a b//b c//c` with normals, `f a b c` without.
    let with_n = !m.normals.is_empty();
    let corner = |w: &mut W, i: u32| -> std::io::Result<()> {
        if with_n {
            write!(w, " {}//{}", i + 1, i + 1)
        } else {
            write!(w, " {}", i + 1)
        }
    };
    for f in m
        .tris
        .iter()
        .map(|t| &t[..])
        .chain(m.quads.iter().map(|q| &q[..]))
    {
        w.write_all(b"f")?;
        for &i in f {
            corner(w, i)?;
        }
        w.write_all(b"\n")?;
    }
    Ok(())
}

fn write_ply<W: Write>(w: &mut W, m: &Mesh) -> std::io::Result<()> {
    write!(
        w,
        "ply\nformat binary_little_endian 1.0\ncomment upres {}\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n{}element face {}\n\
         property list uchar int vertex_indices\nend_header\n",
        env!("CARGO_PKG_VERSION"),
        m.positions.len(),
        if m.normals.is_empty() {
            ""
        } else {
            "property float nx\nproperty float ny\nproperty float nz\n"
        },
        m.tris.len() + m.quads.len()
    )?;
    for (k, p) in m.positions.iter().enumerate() {
        for c in p.iter().chain(m.normals.get(k).into_iter().flatten()) {
            w.write_all(&c.to_le_bytes())?;
        }
    }
    for t in &m.tris {
        w.write_all(&[3u8])?;
        for &i in t {
            w.write_all(&(i as i32).to_le_bytes())?;
        }
    }
    for q in &m.quads {
        w.write_all(&[4u8])?;
        for &i in q {
            w.write_all(&(i as i32).to_le_bytes())?;
        }
    }
    Ok(())
}

/// Signed volume enclosed by the mesh (positive when faces wind counter-clockwise seen from
/// outside).
pub(crate) fn signed_volume(m: &Mesh) -> f64 {
    let p = |i: u32| {
        let v = m.positions[i as usize];
        [v[0] as f64, v[1] as f64, v[2] as f64]
    };
    let tet = |a: [f64; 3], b: [f64; 3], c: [f64; 3]| {
        (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
            + a[2] * (b[0] * c[1] - b[1] * c[0]))
            / 6.0
    };
    let mut v = 0.0;
    for t in &m.tris {
        v += tet(p(t[0]), p(t[1]), p(t[2]));
    }
    for q in &m.quads {
        v += tet(p(q[0]), p(q[1]), p(q[2])) + tet(p(q[0]), p(q[2]), p(q[3]));
    }
    v
}

/// Reverses the winding of every face.
pub(crate) fn flip(m: &mut Mesh) {
    for t in &mut m.tris {
        t.swap(1, 2);
    }
    for q in &mut m.quads {
        q.swap(1, 3);
    }
}

/// Area vectors of the faces (a quad as its two triangles), in face order: tris, then quads.
fn face_areas(m: &Mesh) -> impl Iterator<Item = (&[u32], [f64; 3])> + '_ {
    let p = |i: u32| m.positions[i as usize].map(|c| c as f64);
    let tri = move |a: u32, b: u32, c: u32| {
        let (a, b, c) = (p(a), p(b), p(c));
        let (u, v) = (
            [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
            [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
        );
        [
            0.5 * (u[1] * v[2] - u[2] * v[1]),
            0.5 * (u[2] * v[0] - u[0] * v[2]),
            0.5 * (u[0] * v[1] - u[1] * v[0]),
        ]
    };
    let add = |a: [f64; 3], b: [f64; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
    m.tris
        .iter()
        .map(move |t| (&t[..], tri(t[0], t[1], t[2])))
        .chain(
            m.quads
                .iter()
                .map(move |q| (&q[..], add(tri(q[0], q[1], q[2]), tri(q[0], q[2], q[3])))),
        )
}

/// Winds the faces counter-clockwise seen from outside, as the vertex normals (the level
/// set's outward gradient) say: flips them when their area vectors point against the normals
/// on the whole. Without normals the signed volume decides. Vertices without a normal (a
/// vanishing gradient) then get the mean of their faces' normals.
pub(crate) fn orient_outward(m: &mut Mesh) {
    let agreement: f64 = if m.normals.len() == m.positions.len() {
        face_areas(m)
            .map(|(f, a)| {
                f.iter()
                    .map(|&i| {
                        let n = m.normals[i as usize];
                        a[0] * n[0] as f64 + a[1] * n[1] as f64 + a[2] * n[2] as f64
                    })
                    .sum::<f64>()
            })
            .sum()
    } else {
        0.0
    };
    let outward = if agreement != 0.0 {
        agreement > 0.0
    } else {
        signed_volume(m) >= 0.0
    };
    if !outward {
        flip(m);
    }
    if m.normals.len() != m.positions.len() || m.normals.iter().all(|n| *n != [0.0; 3]) {
        return;
    }
    let mut acc = vec![[0f64; 3]; m.positions.len()];
    for (f, a) in face_areas(m) {
        for &i in f {
            let s = &mut acc[i as usize];
            (0..3).for_each(|k| s[k] += a[k]);
        }
    }
    for (n, s) in m.normals.iter_mut().zip(acc) {
        let len = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
        if *n == [0.0; 3] && len > 0.0 {
            *n = s.map(|c| (c / len) as f32);
        }
    }
}
