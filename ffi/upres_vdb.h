/*
 * upres_vdb.h: the plain C interface of upres' OpenVDB shim (ffi/upres_vdb_*.cpp).
 *
 * Only the `upres` command-line program links this shim (never libupres.so: a host such as
 * Houdini has its own OpenVDB). Rust bindings are generated from this header alone by bindgen.
 *
 * Conventions
 * - Every function returning UvStatus catches every C++ exception; on failure the message is
 *   available from uv_last_error() on the same thread until the next call of this API there.
 * - Handles are opaque and owned by the caller; free them with the matching *_free function
 *   (NULL is accepted). A handle may be used from one thread at a time.
 * - Files are always opened with delayed loading off (no memory mapping).
 * - Point attributes of a type or codec OpenVDB does not know never make a file unreadable:
 *   their bytes are read past and they are reported as UV_ATTR_SKIPPED. Blender's particle
 *   flag codec (int32 "trnc") is registered, so Blender's liquid caches read in full.
 * - Arrays are structure of arrays: positions are xyz triples of float, n points = 3n floats.
 * - Index space of level sets: voxel (i,j,k) has its centre at world (i,j,k)*voxel_size
 *   (OpenVDB's createLinearTransform(voxel_size)), unless a file says otherwise.
 */
#ifndef UPRES_VDB_H
#define UPRES_VDB_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/** Result of a call. */
typedef enum UvStatus {
    UV_OK = 0,
    /** Cannot open, read or write a file, or it is not a VDB file. */
    UV_ERR_IO = 1,
    /** A grid or an attribute is missing. */
    UV_ERR_KEY = 2,
    /** A grid or an attribute has a type or class that is not supported. */
    UV_ERR_TYPE = 3,
    /** An argument or a value read is invalid. */
    UV_ERR_VALUE = 4,
    /** An allocation failed (for damaged files: a bogus size). */
    UV_ERR_MEMORY = 5,
    /** The file's content is damaged or inconsistent. */
    UV_ERR_CORRUPT = 6,
    /** Anything else. */
    UV_ERR_OTHER = 7
} UvStatus;

/** Value kinds of point attributes as seen through this API. */
typedef enum UvAttrKind {
    /** The attribute does not exist. */
    UV_ATTR_NONE = 0,
    /** float (also read from double or half storage). */
    UV_ATTR_FLOAT = 1,
    /** vec3s (also read from vec3d or vec3h storage). */
    UV_ATTR_VEC3F = 2,
    /** int32 (read as int64). */
    UV_ATTR_INT32 = 3,
    /** int64. */
    UV_ATTR_INT64 = 4,
    /** Any other type (strings, groups, matrices, ...): cannot be read through this API. */
    UV_ATTR_OTHER = 5,
    /** A type or codec this OpenVDB has no factory for (not registered, e.g. written by an
     *  application with its own codecs): its bytes were read past, its values are unknown;
     *  the rest of the grid reads normally. */
    UV_ATTR_SKIPPED = 6
} UvAttrKind;

/** Position codecs for writing point grids. */
typedef enum UvPosCodec {
    /** 16-bit fixed point, voxel relative (Houdini's default, "fxpt16"). */
    UV_POS_FXPT16 = 0,
    /** Full float, voxel relative ("null"). */
    UV_POS_NULL = 1,
    /** 8-bit fixed point ("fxpt8"). */
    UV_POS_FXPT8 = 2
} UvPosCodec;

/** A string metadata entry (written as a StringMetadata). */
typedef struct UvMeta {
    const char *key;
    const char *value;
} UvMeta;

/** The thread's last error message (never NULL; "" when none). */
const char *uv_last_error(void);

/** The OpenVDB library version, e.g. "10.0.1 (ABI 10)". */
const char *uv_openvdb_version(void);

/* ------------------------------------------------------------------------------------------ */
/* File inventory (upres info)                                                                  */

typedef struct UvFile UvFile;

/** Description of one grid; the strings live as long as the UvFile. */
typedef struct UvGridInfo {
    const char *name;
    /** OpenVDB grid type, e.g. "Tree_float_5_4_3", "ptdataidx32_5_4_3" prefixed. */
    const char *type;
    /** "level set", "fog volume", "staggered", "unknown". */
    const char *grid_class;
    /** Value type, e.g. "float", "ptdataidx32". */
    const char *value_type;
    /** Voxel size along x, y, z in world units. */
    double voxel_size[3];
    /** World position of index (0,0,0). */
    double origin[3];
    /** 1 when the transform is linear. */
    int32_t linear;
    /** 1 for a PointDataGrid. */
    int32_t is_points;
    /** 1 for a FloatGrid. */
    int32_t is_float;
    /** Active voxels (leaf voxels and tiles). */
    uint64_t active_voxels;
    /** Index bounding box of the active voxels (min > max when empty). */
    int32_t bbox_min[3];
    int32_t bbox_max[3];
    /** Points of a PointDataGrid (0 otherwise). */
    uint64_t point_count;
    /** Attributes of a PointDataGrid (0 otherwise). */
    uint32_t attribute_count;
    /** Background value of a FloatGrid (0 otherwise). */
    float background;
    /** Size of the grid in memory, bytes. */
    uint64_t memory_bytes;
} UvGridInfo;

/** Description of one point attribute; the strings live as long as the UvFile. */
typedef struct UvAttrInfo {
    const char *name;
    /** Value type, e.g. "vec3s", "float", "int32". */
    const char *value_type;
    /** Codec, e.g. "fxpt16", "null", "trnc", "uvec". */
    const char *codec;
    UvAttrKind kind;
} UvAttrInfo;

/** Opens a file and reads all of its grids (eagerly). */
UvStatus uv_file_open(const char *path, UvFile **out);
void uv_file_free(UvFile *file);
size_t uv_file_grid_count(const UvFile *file);
UvStatus uv_file_grid_info(const UvFile *file, size_t grid, UvGridInfo *out);
UvStatus uv_file_attr_info(const UvFile *file, size_t grid, size_t attr, UvAttrInfo *out);
/** tools::checkLevelSet on a FloatGrid of the file: "" when valid, else the first problem.
 *  The string lives as long as the UvFile. */
UvStatus uv_file_check_levelset(const UvFile *file, size_t grid, const char **report);

/* ------------------------------------------------------------------------------------------ */
/* Point data grids                                                                            */

typedef struct UvPoints UvPoints;

/** Reads the PointDataGrid `grid` (NULL or "": the first PointDataGrid of the file). */
UvStatus uv_points_read(const char *path, const char *grid, UvPoints **out);
void uv_points_free(UvPoints *points);
/** The grid's name (lives as long as the handle). */
const char *uv_points_grid_name(const UvPoints *points);
uint64_t uv_points_count(const UvPoints *points);
/** Kind of an attribute; `type_name` (may be NULL) receives its value type ("" if absent). */
UvAttrKind uv_points_attr_kind(const UvPoints *points, const char *name, const char **type_name);
/** Voxel size of the grid's transform along x (world units). */
double uv_points_voxel_size(const UvPoints *points);
/** Number of attributes of the grid (0 without leaves). */
size_t uv_points_attr_count(const UvPoints *points);
/** Description of attribute `attr` (0 .. count-1, descriptor order); the strings live as long
 *  as the handle. */
UvStatus uv_points_attr_info(const UvPoints *points, size_t attr, UvAttrInfo *out);
/** World positions (transform applied): 3n floats. */
UvStatus uv_points_positions(const UvPoints *points, float *xyz, uint64_t n);
/** A float (comps = 1) or vec3 (comps = 3) attribute: comps*n floats. */
UvStatus uv_points_attr_float(const UvPoints *points, const char *name, uint32_t comps,
                              float *out, uint64_t n);
/** An int32 or int64 attribute: n values. */
UvStatus uv_points_attr_int(const UvPoints *points, const char *name, int64_t *out, uint64_t n);

/** One attribute to write: FLOAT (n floats), VEC3F (3n floats), INT32 (n int32), INT64. */
typedef struct UvAttrIn {
    const char *name;
    UvAttrKind kind;
    const void *data;
} UvAttrIn;

/** A point grid to write. */
typedef struct UvPointsOut {
    /** Grid name (NULL: "points"). */
    const char *grid_name;
    uint64_t count;
    /** World positions, 3*count floats (must be finite). */
    const float *positions;
    UvPosCodec codec;
    /** Voxel size; <= 0: points::computeVoxelSize with points_per_voxel. */
    double voxel_size;
    /** Target points per voxel for the automatic voxel size (0: 8). */
    uint32_t points_per_voxel;
    /** Post-translation of the transform (index (0,0,0) lands here). */
    double translation[3];
    const UvAttrIn *attrs;
    size_t attr_count;
    const UvMeta *meta;
    size_t meta_count;
} UvPointsOut;

/** Writes a file with one PointDataGrid (Blosc compression); `voxel_size_out` (may be NULL)
 *  receives the voxel size used. */
UvStatus uv_points_write(const char *path, const UvPointsOut *desc, double *voxel_size_out);

/** Test fixtures only: renames attribute `name` of the first PointDataGrid of `path` to
 *  `new_name` (OpenVDB refuses to drop "P", but renames it) and writes to `out_path`. */
UvStatus uv_points_rename_attribute(const char *path, const char *name, const char *new_name,
                                    const char *out_path);

/** Test fixtures only: adds an int32 vector attribute (vec3i, a type this API cannot read)
 *  named `name` to the first PointDataGrid of `path`, writes to `out_path`. */
UvStatus uv_points_add_vec3i_attribute(const char *path, const char *name, const char *out_path);

/** Test fixtures only: adds a float attribute `name` (value 0.5) of type "float_fxpt16"
 *  (FixedPointCodec<false, PositionRange> on a float), a valid OpenVDB type that OpenVDB does
 *  not register by default (this process registers it), to the first PointDataGrid of `path`,
 *  writes to `out_path`. Other processes read it as an attribute of an unknown type. */
UvStatus uv_points_add_unregistered_attribute(const char *path, const char *name,
                                              const char *out_path);

/* ------------------------------------------------------------------------------------------ */
/* Level sets (FloatGrid, class level set)                                                     */

typedef struct UvLevelSet UvLevelSet;

/** Summary of a level set grid. */
typedef struct UvLevelSetInfo {
    double voxel_size;
    /** World position of index (0,0,0). */
    double origin[3];
    float background;
    /** 1 when the class is "level set". */
    int32_t is_level_set;
    /** 1 when the transform is linear, uniformly scaled, translated, not rotated. */
    int32_t axis_aligned;
    uint64_t active_voxels;
    /** Index bounding box of the active voxels (min > max when empty). */
    int32_t bbox_min[3];
    int32_t bbox_max[3];
} UvLevelSetInfo;

/** A level set from a sparse narrow band stored by 8^3 leaf: `leaves` leaf origins (3 ints
 *  each, multiples of 8, strictly increasing lexicographically), their active-voxel masks
 *  (8 words each, OpenVDB's LeafNode value-mask order: bit (li*64 + lj*8 + lk) for voxel
 *  origin + (li, lj, lk)) and the n active voxels' signed distances `values` (inside
 *  negative), leaf by leaf in mask bit order. Builds a FloatGrid with `background` outside
 *  the band, signed flood fill (inside = -background) and pruning. */
UvStatus uv_levelset_from_leaves(double voxel_size, float background, const int32_t *origins,
                                 const uint64_t *masks, uint64_t leaves, const float *values,
                                 uint64_t n, UvLevelSet **out);
/** A smoothed particle surface, the way an artist makes one from a particle cache (VDB from
 *  Particles, then dilate, erode, smooth): spheres of radius `radius + dilation` around the n
 *  points (tools::ParticlesToLevelSet), redistanced and widened inwards by fast sweeping
 *  (tools::sdfToSdf, tools::dilateSdf), eroded by `dilation` into a narrow band of
 *  `half_width` voxels, then `passes` Gaussian passes (width 1, first-order
 *  renormalization) of tools::LevelSetFilter. Named "coarse". */
UvStatus uv_levelset_from_particles_smooth(const float *xyz, uint64_t n, float radius,
                                           float dilation, uint32_t passes, double voxel_size,
                                           float half_width, UvLevelSet **out);
/** Reads the FloatGrid `grid` (NULL or "": the first level set FloatGrid, else the first
 *  FloatGrid) of a file. */
UvStatus uv_levelset_read(const char *path, const char *grid, UvLevelSet **out);
void uv_levelset_free(UvLevelSet *ls);
/** The grid's name (lives as long as the handle). */
const char *uv_levelset_name(const UvLevelSet *ls);
UvStatus uv_levelset_set_name(UvLevelSet *ls, const char *name);
/** Adds a string metadata entry to the grid. */
UvStatus uv_levelset_set_meta(UvLevelSet *ls, const char *key, const char *value);
UvStatus uv_levelset_info(const UvLevelSet *ls, UvLevelSetInfo *out);
/** Widens the narrow band so that it holds the signed distance at least `width` (world
 *  units) from the surface on both sides (fast sweeping, tools::dilateSdf); the background
 *  becomes the largest distance. A band already that wide is left as it is. */
UvStatus uv_levelset_widen(UvLevelSet *ls, double width);
/** tools::checkLevelSet: `report` receives "" when valid, else the first problem found (lives
 *  until the next call on this handle). */
UvStatus uv_levelset_check(UvLevelSet *ls, const char **report);
/** Writes the grids (in order, by their names) to one file (Blosc compression). */
UvStatus uv_levelset_write(const char *path, const UvLevelSet *const *grids, size_t count,
                           const UvMeta *file_meta, size_t meta_count);
/** Trilinear samples at n world positions (3n floats) into `out` (n floats). */
UvStatus uv_levelset_sample(const UvLevelSet *ls, const float *xyz, uint64_t n, float *out);
/** Dense copy of the index box [min, min+dims): dims[0]*dims[1]*dims[2] floats, x fastest. */
UvStatus uv_levelset_dense(const UvLevelSet *ls, const int32_t min[3], const uint32_t dims[3],
                           float *out);

/** A polygon mesh (tools::volumeToMesh). */
typedef struct UvMesh UvMesh;
/** Meshes the `isovalue` surface of a level set (adaptivity 0..1). */
UvStatus uv_levelset_mesh(const UvLevelSet *ls, double isovalue, double adaptivity,
                          UvMesh **out);
void uv_mesh_free(UvMesh *mesh);
/** Counts: vertices, triangles, quads. */
void uv_mesh_counts(const UvMesh *mesh, uint64_t *points, uint64_t *tris, uint64_t *quads);
/** 3*points floats. */
const float *uv_mesh_points(const UvMesh *mesh);
/** 3*points floats: unit normals along the level set's gradient (outward), trilinearly
 *  interpolated from OpenVDB's central differences; (0, 0, 0) where the gradient vanishes. */
const float *uv_mesh_normals(const UvMesh *mesh);
/** 3*tris vertex indices. */
const uint32_t *uv_mesh_tris(const UvMesh *mesh);
/** 4*quads vertex indices. */
const uint32_t *uv_mesh_quads(const UvMesh *mesh);

/** A camera for uv_levelset_render_view; every part has a default. */
typedef struct UvCamera {
    /** 1: the camera sits at `eye`; 0: the framing camera's position (front right, above, at
     *  the distance that shows the whole framing box). */
    int32_t has_eye;
    double eye[3];
    /** 1: the camera looks at `look_at`; 0: at the centre of the framing box. */
    int32_t has_look_at;
    double look_at[3];
    /** Horizontal field of view in degrees, in (1, 170); 0: 44.8 (Houdini's 50 mm lens). */
    double fov_deg;
} UvCamera;
/** Renders a level set with OpenVDB's level set ray tracer, diffuse shading, into `rgb`
 *  (width*height*3 bytes, rows from the top). The camera's defaults frame the world box
 *  [box_lo, box_hi] (three doubles each; NULL: the grid's active bounding box); `camera` NULL
 *  takes every default; world +y is up. Fails with UV_ERR_VALUE on a non-finite eye or
 *  look-at point, when they coincide, or on a field of view outside (1, 170). */
UvStatus uv_levelset_render_view(const UvLevelSet *ls, uint32_t width, uint32_t height,
                                 const double *box_lo, const double *box_hi,
                                 const UvCamera *camera, uint8_t *rgb);

#ifdef __cplusplus
}
#endif

#endif /* UPRES_VDB_H */
