//! Is an output file complete? For `upres surface --skip-existing`.
//!
//! upres writes every file atomically, so a file under its final name is complete unless
//! something else damaged it (a copy cut short, a full disk on another tool's part). The check
//! reads the file back: a level set `.vdb` through OpenVDB in the isolated reader process (it
//! must have the grid `surface`), an OBJ mesh against the counts in its first line, a binary
//! PLY mesh face by face to its exact size.

use std::path::Path;

/// `Ok(())` when `path` is a complete output of its kind, else why not (missing, damaged).
pub(crate) fn check(path: &Path) -> Result<(), String> {
    let meta = std::fs::metadata(path).map_err(|e| format!("{e}"))?;
    if !meta.is_file() {
        return Err("not a regular file".into());
    }
    if meta.len() == 0 {
        return Err("empty".into());
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "vdb" => check_vdb(path),
        "obj" => check_obj(&std::fs::read(path).map_err(|e| e.to_string())?),
        "ply" => check_mesh_ply(&std::fs::read(path).map_err(|e| e.to_string())?),
        _ => Err(format!("unknown output type .{ext}")),
    }
}

fn check_vdb(path: &Path) -> Result<(), String> {
    let grids = crate::vdb::worker::read_info(path, false).map_err(|e| e.to_string())?;
    if grids.iter().any(|g| g.name == "surface") {
        Ok(())
    } else {
        Err("no grid 'surface'".into())
    }
}

/// An OBJ written by upres: `# upres V: N vertices, T triangles, Q quads`, then exactly N `v`
/// and T + Q `f` lines, the last one ended by a newline.
fn check_obj(data: &[u8]) -> Result<(), String> {
    let text = std::str::from_utf8(data).map_err(|_| "not UTF-8 text".to_string())?;
    if !text.ends_with('\n') {
        return Err("the last line is cut".into());
    }
    let first = text.lines().next().unwrap_or("");
    let counts: Vec<u64> = first
        .split_once(": ")
        .map(|(_, c)| c)
        .unwrap_or("")
        .split(", ")
        .filter_map(|part| part.split_whitespace().next()?.parse().ok())
        .collect();
    if !first.starts_with("# upres ") || counts.len() != 3 {
        return Err("no upres header line with the counts".into());
    }
    let (mut v, mut f) = (0u64, 0u64);
    for l in text.lines() {
        if l.starts_with("v ") {
            v += 1;
        } else if l.starts_with("f ") {
            f += 1;
        }
    }
    if v != counts[0] || f != counts[1] + counts[2] {
        return Err(format!(
            "{v} vertices and {f} faces, the header says {} and {}",
            counts[0],
            counts[1] + counts[2]
        ));
    }
    Ok(())
}

/// A binary little-endian PLY mesh: vertices of 3 or 6 floats, faces as uchar-counted int lists,
/// ending exactly after the last face.
fn check_mesh_ply(data: &[u8]) -> Result<(), String> {
    let end = b"end_header\n";
    let h = data
        .windows(end.len())
        .position(|w| w == end)
        .ok_or("no PLY header")?;
    let header = std::str::from_utf8(&data[..h]).map_err(|_| "bad PLY header".to_string())?;
    if !header.starts_with("ply\nformat binary_little_endian 1.0\n") {
        return Err("not a binary little-endian PLY file".into());
    }
    let count = |elem: &str| -> Result<u64, String> {
        header
            .lines()
            .find_map(|l| l.strip_prefix(&format!("element {elem} ")))
            .and_then(|n| n.trim().parse().ok())
            .ok_or_else(|| format!("no element {elem}"))
    };
    let (nv, nf) = (count("vertex")?, count("face")?);
    // Vertices of 3 floats (x y z) or 6 (with nx ny nz): the float properties of the vertex
    // element.
    let stride = 4 * header
        .split("element ")
        .find(|e| e.starts_with("vertex "))
        .map_or(0, |e| {
            e.lines()
                .filter(|l| l.starts_with("property float "))
                .count()
        }) as u64;
    if stride != 12 && stride != 24 {
        return Err(format!("vertices of {} floats", stride / 4));
    }
    let mut at = (h + end.len()) as u64 + nv.checked_mul(stride).ok_or("bad vertex count")?;
    for _ in 0..nf {
        let k = *data.get(at as usize).ok_or("cut inside the faces")? as u64;
        at += 1 + 4 * k;
    }
    match at.cmp(&(data.len() as u64)) {
        std::cmp::Ordering::Equal => Ok(()),
        std::cmp::Ordering::Greater => Err("cut inside the faces".into()),
        std::cmp::Ordering::Less => Err("data after the last face".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obj_and_ply_meshes_are_checked_to_the_last_byte() {
        let obj = b"# upres 0.1.0: 3 vertices, 1 triangles, 0 quads\nv 0 0 0\nv 1 0 0\nv 0 1 0\n\
                    f 1 2 3\n";
        assert_eq!(check_obj(obj), Ok(()));
        for cut in [obj.len() - 1, obj.len() - 8, 60] {
            assert!(check_obj(&obj[..cut]).is_err(), "{cut}");
        }
        assert!(check_obj(b"v 0 0 0\n").is_err());

        let mut ply = b"ply\nformat binary_little_endian 1.0\ncomment upres\nelement vertex 3\n\
                        property float x\nproperty float y\nproperty float z\nelement face 1\n\
                        property list uchar int vertex_indices\nend_header\n"
            .to_vec();
        ply.extend_from_slice(&[0u8; 36]);
        ply.push(3);
        for i in 0..3i32 {
            ply.extend_from_slice(&i.to_le_bytes());
        }
        assert_eq!(check_mesh_ply(&ply), Ok(()));
        for cut in [ply.len() - 1, ply.len() - 13, ply.len() - 14, 20] {
            assert!(check_mesh_ply(&ply[..cut]).is_err(), "{cut}");
        }
        let mut longer = ply.clone();
        longer.push(0);
        assert!(check_mesh_ply(&longer).is_err());

        // With vertex normals: 6 floats a vertex.
        let mut with_n = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n\
                           property float x\nproperty float y\nproperty float z\n\
                           property float nx\nproperty float ny\nproperty float nz\n\
                           element face 1\nproperty list uchar int vertex_indices\nend_header\n"
            .to_vec();
        with_n.extend_from_slice(&[0u8; 72]);
        with_n.push(3);
        for i in 0..3i32 {
            with_n.extend_from_slice(&i.to_le_bytes());
        }
        assert_eq!(check_mesh_ply(&with_n), Ok(()));
        assert!(check_mesh_ply(&with_n[..with_n.len() - 37]).is_err());
    }
}
