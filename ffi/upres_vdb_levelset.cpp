// upres OpenVDB shim, part 2: level sets (build from a narrow band or from particles, read,
// write, sample, dense copy, diagnostics), meshing and the ray-traced preview.

#include "upres_vdb_common.hpp"

#include <openvdb/tools/Diagnostics.h>
#include <openvdb/math/Operators.h>
#include <openvdb/tools/ChangeBackground.h>
#include <openvdb/tools/FastSweeping.h>
#include <openvdb/tools/Interpolation.h>
#include <openvdb/tools/LevelSetFilter.h>
#include <openvdb/tools/LevelSetUtil.h>
#include <openvdb/tools/ParticlesToLevelSet.h>
#include <openvdb/tools/Prune.h>
#include <openvdb/tools/RayTracer.h>
#include <openvdb/tools/SignedFloodFill.h>
#include <openvdb/tools/VolumeToMesh.h>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>

using namespace openvdb;
using uvshim::Error;
using uvshim::sq;

namespace {

std::string grid_list(const GridPtrVec& grids)
{
    std::string s;
    for (const auto& g : grids) {
        if (!s.empty()) s += ", ";
        s += sq(g->getName()) + " (" + g->type() + ")";
    }
    return s.empty() ? "none" : s;
}

UvLevelSet* wrap(FloatGrid::Ptr grid)
{
    auto* h = new UvLevelSet;
    h->grid = std::move(grid);
    h->name = h->grid->getName();
    return h;
}

/// True when the transform is linear with a uniform scale, no rotation and no shear.
bool axis_aligned(const math::Transform& xf)
{
    if (!xf.isLinear()) return false;
    const math::Mat4d m = xf.baseMap()->getAffineMap()->getMat4();
    const double s = m(0, 0);
    if (!(s > 0.0) || !std::isfinite(s)) return false;
    for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) {
            const double want = (r == c) ? s : 0.0;
            if (std::abs(m(r, c) - want) > 1e-9 * s) return false;
        }
    }
    return true;
}

/// Particle list for tools::ParticlesToLevelSet over a flat xyz array.
struct ParticleArray {
    using PosType = Vec3R;
    const float* xyz;
    size_t n;
    size_t size() const { return n; }
    void getPos(size_t i, Vec3R& p) const { p = Vec3R(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]); }
};

/// Diffuse preview shading: a key light from above plus a head light, light blue.
class PreviewShader : public tools::BaseShader {
public:
    tools::Film::RGBA operator()(const Vec3R&, const Vec3R& normal, const Vec3R& dir) const override
    {
        const Vec3R key = Vec3R(0.35, 1.0, 0.45).unit();
        const double k = std::max(0.0, normal.dot(key));
        const double head = std::abs(normal.dot(dir));
        const float i = float(std::min(1.0, 0.08 + 0.55 * k + 0.37 * head));
        return tools::Film::RGBA(0.55f * i, 0.78f * i, 1.0f * i, 1.0f);
    }
    BaseShader* copy() const override { return new PreviewShader(*this); }
};

}  // namespace

extern "C" UvStatus uv_levelset_from_leaves(double voxel_size, float background,
                                            const int32_t* origins, const uint64_t* masks,
                                            uint64_t leaves, const float* values, uint64_t n,
                                            UvLevelSet** out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(out != nullptr, UV_ERR_VALUE, "null output handle");
        *out = nullptr;
        UV_REQUIRE(std::isfinite(voxel_size) && voxel_size > 0.0, UV_ERR_VALUE,
                "voxel size must be finite and > 0");
        UV_REQUIRE(std::isfinite(background) && background > 0.0f, UV_ERR_VALUE,
                "background must be finite and > 0");
        UV_REQUIRE((origins && masks) || leaves == 0, UV_ERR_VALUE, "null leaf arrays");
        UV_REQUIRE(values || n == 0, UV_ERR_VALUE, "null band values");
        using Leaf = FloatTree::LeafNodeType;
        static_assert(Leaf::DIM == 8, "upres stores 8^3 leaves");
        FloatGrid::Ptr grid = FloatGrid::create(background);
        grid->setTransform(math::Transform::createLinearTransform(voxel_size));
        grid->setGridClass(GRID_LEVEL_SET);
        const float limit = background * (1.0f + 1e-5f);
        FloatTree& tree = grid->tree();
        uint64_t at = 0;
        for (uint64_t l = 0; l < leaves; ++l) {
            const int32_t* o = origins + 3 * l;
            UV_REQUIRE((o[0] & 7) == 0 && (o[1] & 7) == 0 && (o[2] & 7) == 0, UV_ERR_VALUE,
                    "leaf " + std::to_string(l) + " has an origin that is not a multiple of 8");
            UV_REQUIRE(l == 0 || std::lexicographical_compare(o - 3, o, o, o + 3), UV_ERR_VALUE,
                    "leaf " + std::to_string(l) + " is not after the one before it");
            // Inactive voxels hold the background, as a tree's new leaves do.
            auto leaf = std::make_unique<Leaf>(Coord(o[0], o[1], o[2]), background, false);
            for (int w = 0; w < 8; ++w) {
                for (uint64_t word = masks[8 * l + w]; word != 0; word &= word - 1) {
                    UV_REQUIRE(at < n, UV_ERR_VALUE, "the leaves' masks hold more voxels than the " +
                            std::to_string(n) + " values");
                    const float v = values[at];
                    UV_REQUIRE(std::isfinite(v) && std::abs(v) <= limit, UV_ERR_VALUE,
                            "band value " + std::to_string(at) + " (" + std::to_string(v) +
                                ") is not finite or exceeds the background " +
                                std::to_string(background));
                    const Index offset = Index(64 * w + __builtin_ctzll(word));
                    leaf->setValueOn(offset, std::max(-background, std::min(background, v)));
                    ++at;
                }
            }
            tree.addLeaf(leaf.release());
        }
        UV_REQUIRE(at == n, UV_ERR_VALUE, "the leaves' masks hold " + std::to_string(at) +
                " voxels but there are " + std::to_string(n) + " values");
        tools::signedFloodFill(tree);
        tools::pruneLevelSet(tree);
        grid->setName("surface");
        *out = wrap(grid);
    });
}

extern "C" UvStatus uv_levelset_from_particles_smooth(const float* xyz, uint64_t n, float radius,
                                                      float dilation, uint32_t passes,
                                                      double voxel_size, float half_width,
                                                      UvLevelSet** out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(out != nullptr, UV_ERR_VALUE, "null output handle");
        *out = nullptr;
        UV_REQUIRE(xyz || n == 0, UV_ERR_VALUE, "null positions");
        UV_REQUIRE(std::isfinite(voxel_size) && voxel_size > 0.0, UV_ERR_VALUE,
                "voxel size must be finite and > 0");
        UV_REQUIRE(std::isfinite(half_width) && half_width >= 1.0f, UV_ERR_VALUE,
                "half width must be >= 1 voxel");
        UV_REQUIRE(std::isfinite(dilation) && dilation >= 0.0f, UV_ERR_VALUE,
                "dilation must be finite and >= 0");
        UV_REQUIRE(passes <= 100, UV_ERR_VALUE, "at most 100 smoothing passes");
        UV_REQUIRE(std::isfinite(radius) && radius + dilation >= 1.5 * voxel_size, UV_ERR_VALUE,
                "particle radius " + std::to_string(radius + dilation) + " is below 1.5 voxels (" +
                    std::to_string(1.5 * voxel_size) + ")");
        for (uint64_t i = 0; i < 3 * n; ++i) {
            UV_REQUIRE(std::isfinite(xyz[i]), UV_ERR_VALUE, "a particle position is not finite");
        }
        // The dilated spheres in a thin band (the rasterizer's cost grows with its width).
        const float raster_width = 2.0f;
        FloatGrid::Ptr grid = createLevelSet<FloatGrid>(voxel_size, raster_width);
        {
            tools::ParticlesToLevelSet<FloatGrid> raster(*grid);
            const ParticleArray list{xyz, size_t(n)};
            raster.rasterizeSpheres(list, radius + dilation);
            raster.finalize(/*prune=*/true);
        }
        const float bg = float(half_width * voxel_size);
        if (grid->activeVoxelCount() > 0) {
            // Inside, the rasterizer's values are depths into the nearest sphere, not into the
            // union: redistance (fast sweeping) and widen the band inwards by fast sweeping,
            // so that it still holds `half_width` voxels once eroded.
            grid = tools::sdfToSdf(*grid, 0.0f, 1);
            const int inwards = int(std::ceil(half_width + dilation / voxel_size - raster_width));
            if (inwards > 0) {
                grid = tools::dilateSdf(*grid, inwards, tools::NN_FACE, 1,
                                        tools::FastSweepingDomain::SWEEP_LESS_THAN_ISOVALUE);
            }
            // Erosion: the surface moves in by `dilation`; the band is trimmed to
            // `half_width` voxels.
            for (auto leaf = grid->tree().beginLeaf(); leaf; ++leaf) {
                for (auto it = leaf->beginValueOn(); it; ++it) {
                    const float v = *it + dilation;
                    if (std::abs(v) >= bg) {
                        leaf->setValueOff(it.pos(), v < 0.0f ? -bg : bg);
                    } else {
                        it.setValue(v);
                    }
                }
            }
        }
        tools::changeLevelSetBackground(grid->tree(), bg);
        tools::pruneLevelSet(grid->tree());
        if (passes > 0 && grid->activeVoxelCount() > 0) {
            tools::LevelSetFilter<FloatGrid> filter(*grid);
            // First-order renormalization after each pass: a third of the cost of the default
            // fifth-order one (HJWENO5, TVD_RK2), enough for a light smoothing.
            filter.setSpatialScheme(math::FIRST_BIAS);
            filter.setTemporalScheme(math::TVD_RK1);
            for (uint32_t k = 0; k < passes; ++k) filter.gaussian(1);
        }
        grid->setGridClass(GRID_LEVEL_SET);
        grid->setName("coarse");
        *out = wrap(grid);
    });
}

extern "C" UvStatus uv_levelset_read(const char* path, const char* name, UvLevelSet** out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(out != nullptr, UV_ERR_VALUE, "null output handle");
        *out = nullptr;
        io::File f(path ? path : "");
        uvshim::open_file(f, path);
        auto meta = f.readAllGridMetadata();
        std::string chosen;
        if (name && *name) {
            GridBase::Ptr found;
            for (const auto& g : *meta) {
                if (g->getName() == name) {
                    found = g;
                    break;
                }
            }
            UV_REQUIRE(found != nullptr, UV_ERR_KEY,
                    "no grid named " + sq(name) + " (grids: " + grid_list(*meta) + ")");
            UV_REQUIRE(found->isType<FloatGrid>(), UV_ERR_TYPE,
                    "grid " + sq(name) + " is a " + found->type() +
                        ", not a float grid (FloatGrid level set)");
            chosen = name;
        } else {
            bool have = false;
            for (const auto& g : *meta) {
                if (g->isType<FloatGrid>() && g->getGridClass() == GRID_LEVEL_SET) {
                    chosen = g->getName();
                    have = true;
                    break;
                }
            }
            for (const auto& g : *meta) {
                if (have) break;
                if (g->isType<FloatGrid>()) {
                    chosen = g->getName();
                    have = true;
                }
            }
            UV_REQUIRE(have, UV_ERR_KEY,
                    "the file has no float grid (level set) (grids: " + grid_list(*meta) + ")");
        }
        auto grid = gridPtrCast<FloatGrid>(f.readGrid(chosen));
        f.close();
        UV_REQUIRE(grid != nullptr, UV_ERR_TYPE, "grid " + sq(chosen) + " is not a float grid");
        UV_REQUIRE(std::isfinite(grid->background()), UV_ERR_CORRUPT,
                "grid " + sq(chosen) + ": the background value is not finite");
        for (auto it = grid->tree().cbeginValueAll(); it; ++it) {
            UV_REQUIRE(std::isfinite(*it), UV_ERR_CORRUPT,
                    "grid " + sq(chosen) + " has non-finite values (damaged file)");
        }
        *out = wrap(grid);
    });
}

extern "C" void uv_levelset_free(UvLevelSet* ls) { delete ls; }

extern "C" const char* uv_levelset_name(const UvLevelSet* ls) { return ls ? ls->name.c_str() : ""; }

extern "C" UvStatus uv_levelset_set_name(UvLevelSet* ls, const char* name)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls && name, UV_ERR_VALUE, "null argument");
        ls->grid->setName(name);
        ls->name = name;
    });
}

extern "C" UvStatus uv_levelset_set_meta(UvLevelSet* ls, const char* key, const char* value)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls && key && *key && value, UV_ERR_VALUE, "null argument");
        ls->grid->insertMeta(key, StringMetadata(value));
    });
}

extern "C" UvStatus uv_levelset_info(const UvLevelSet* ls, UvLevelSetInfo* out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls && out, UV_ERR_VALUE, "null argument");
        std::memset(out, 0, sizeof(*out));
        const FloatGrid& g = *ls->grid;
        const math::Transform& xf = g.transform();
        out->voxel_size = xf.voxelSize()[0];
        const Vec3d o = xf.indexToWorld(Vec3d(0.0));
        for (int k = 0; k < 3; ++k) out->origin[k] = o[k];
        out->background = g.background();
        out->is_level_set = g.getGridClass() == GRID_LEVEL_SET ? 1 : 0;
        out->axis_aligned = axis_aligned(xf) ? 1 : 0;
        out->active_voxels = g.activeVoxelCount();
        const CoordBBox bb = g.evalActiveVoxelBoundingBox();
        for (int k = 0; k < 3; ++k) {
            out->bbox_min[k] = bb.min()[k];
            out->bbox_max[k] = bb.max()[k];
        }
    });
}

extern "C" UvStatus uv_levelset_widen(UvLevelSet* ls, double width)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls != nullptr, UV_ERR_VALUE, "null argument");
        UV_REQUIRE(std::isfinite(width) && width >= 0.0, UV_ERR_VALUE,
                "the width must be finite and >= 0");
        FloatGrid::Ptr grid = ls->grid;
        const double vs = grid->transform().voxelSize()[0];
        // The band holds the distances below its background; trilinear samples within
        // `width` of the surface read voxels up to about two voxels farther.
        const double missing = (width + 2.0 * vs - double(grid->background())) / vs;
        if (missing <= 0.0 || grid->activeVoxelCount() == 0) return;
        // Fast sweeping on both sides. Face, edge and vertex neighbours: n steps cover every
        // voxel within n voxels (Euclidean) of the old band.
        grid = tools::dilateSdf(*grid, int(std::ceil(missing)), tools::NN_FACE_EDGE_VERTEX, 1,
                                tools::FastSweepingDomain::SWEEP_ALL);
        // The background becomes the largest distance: beyond the band the distance is only
        // known to be at least that (the sweep leaves no meaningful background of its own).
        float top = 0.0f;
        for (auto it = grid->cbeginValueOn(); it; ++it) top = std::max(top, std::abs(*it));
        UV_REQUIRE(top > 0.0f && std::isfinite(top), UV_ERR_OTHER,
                "widening the narrow band gave no finite distances");
        tools::changeLevelSetBackground(grid->tree(), top);
        grid->setGridClass(GRID_LEVEL_SET);
        ls->grid = grid;
    });
}

extern "C" UvStatus uv_levelset_check(UvLevelSet* ls, const char** report)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls && report, UV_ERR_VALUE, "null argument");
        ls->report = tools::checkLevelSet(*ls->grid, 9);
        *report = ls->report.c_str();
    });
}

extern "C" UvStatus uv_file_check_levelset(const UvFile* cfile, size_t index, const char** report)
{
    return uvshim::guard([&] {
        UV_REQUIRE(cfile && report, UV_ERR_VALUE, "null argument");
        UV_REQUIRE(index < cfile->grids.size(), UV_ERR_VALUE, "grid index out of range");
        auto* file = const_cast<UvFile*>(cfile);
        auto g = gridConstPtrCast<FloatGrid>(file->grids[index]);
        UV_REQUIRE(g != nullptr, UV_ERR_TYPE, "not a float grid");
        file->report = tools::checkLevelSet(*g, 9);
        *report = file->report.c_str();
    });
}

extern "C" UvStatus uv_levelset_write(const char* path, const UvLevelSet* const* grids, size_t count,
                                      const UvMeta* meta, size_t meta_count)
{
    return uvshim::guard([&] {
        UV_REQUIRE(grids || count == 0, UV_ERR_VALUE, "null grid list");
        GridCPtrVec out;
        for (size_t i = 0; i < count; ++i) {
            UV_REQUIRE(grids[i] != nullptr, UV_ERR_VALUE, "null grid");
            out.push_back(grids[i]->grid);
        }
        MetaMap m;
        for (size_t i = 0; i < meta_count; ++i) {
            UV_REQUIRE(meta[i].key && *meta[i].key && meta[i].value, UV_ERR_VALUE,
                    "metadata entry without key or value");
            m.insertMeta(meta[i].key, StringMetadata(meta[i].value));
        }
        uvshim::write_file(path, out, m);
    });
}

extern "C" UvStatus uv_levelset_sample(const UvLevelSet* ls, const float* xyz, uint64_t n, float* out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls && ((xyz && out) || n == 0), UV_ERR_VALUE, "null argument");
        tools::GridSampler<FloatGrid::ConstAccessor, tools::BoxSampler> s(
            ls->grid->getConstAccessor(), ls->grid->transform());
        for (uint64_t i = 0; i < n; ++i) {
            out[i] = s.wsSample(Vec3d(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]));
        }
    });
}

extern "C" UvStatus uv_levelset_dense(const UvLevelSet* ls, const int32_t min[3],
                                      const uint32_t dims[3], float* out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls && min && dims && out, UV_ERR_VALUE, "null argument");
        FloatGrid::ConstAccessor acc = ls->grid->getConstAccessor();
        uint64_t k = 0;
        for (uint32_t z = 0; z < dims[2]; ++z) {
            for (uint32_t y = 0; y < dims[1]; ++y) {
                for (uint32_t x = 0; x < dims[0]; ++x) {
                    out[k++] = acc.getValue(Coord(min[0] + int32_t(x), min[1] + int32_t(y),
                                                  min[2] + int32_t(z)));
                }
            }
        }
    });
}

struct UvMesh {
    std::vector<Vec3s> points;
    std::vector<Vec3s> normals;
    std::vector<Vec3I> tris;
    std::vector<Vec4I> quads;
};

namespace {

/// Unit normals along +grad(phi) (outward, inside is negative) at the mesh points: OpenVDB's
/// central-difference gradient at the eight voxels around a point, interpolated trilinearly.
/// (0, 0, 0) where the gradient vanishes.
void vertex_normals(const FloatGrid& g, const std::vector<Vec3s>& points, std::vector<Vec3s>& out)
{
    out.assign(points.size(), Vec3s(0.0f));
    const math::Transform& xf = g.transform();
    tbb::parallel_for(tbb::blocked_range<size_t>(0, points.size(), 1024),
                      [&](const tbb::blocked_range<size_t>& r) {
        FloatGrid::ConstAccessor acc = g.getConstAccessor();
        for (size_t i = r.begin(); i != r.end(); ++i) {
            const Vec3d w(points[i]);
            const Vec3d x = xf.worldToIndex(w);
            const Coord c0(int(std::floor(x[0])), int(std::floor(x[1])), int(std::floor(x[2])));
            const Vec3d f = x - c0.asVec3d();
            Vec3d grad(0.0);
            for (int c = 0; c < 8; ++c) {
                const Coord ijk = c0.offsetBy(c & 1, (c >> 1) & 1, (c >> 2) & 1);
                const double wt = ((c & 1) ? f[0] : 1.0 - f[0]) * (((c >> 1) & 1) ? f[1] : 1.0 - f[1]) *
                                  (((c >> 2) & 1) ? f[2] : 1.0 - f[2]);
                grad += wt * Vec3d(math::ISGradient<math::CD_2ND>::result(acc, ijk));
            }
            // Index-space gradient to world space (the inverse transpose of the Jacobian).
            const Vec3d gw = xf.baseMap()->applyIJT(grad, w);
            const double len = gw.length();
            if (std::isfinite(len) && len > 1e-12) out[i] = Vec3s(gw / len);
        }
    });
}

}  // namespace

extern "C" UvStatus uv_levelset_mesh(const UvLevelSet* ls, double isovalue, double adaptivity,
                                     UvMesh** out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls && out, UV_ERR_VALUE, "null argument");
        *out = nullptr;
        UV_REQUIRE(std::isfinite(isovalue), UV_ERR_VALUE, "isovalue must be finite");
        UV_REQUIRE(adaptivity >= 0.0 && adaptivity <= 1.0, UV_ERR_VALUE, "adaptivity must be in [0, 1]");
        auto* m = new UvMesh;
        try {
            tools::volumeToMesh(*ls->grid, m->points, m->tris, m->quads, isovalue, adaptivity);
            vertex_normals(*ls->grid, m->points, m->normals);
        } catch (...) {
            delete m;
            throw;
        }
        *out = m;
    });
}

extern "C" void uv_mesh_free(UvMesh* mesh) { delete mesh; }

extern "C" void uv_mesh_counts(const UvMesh* m, uint64_t* points, uint64_t* tris, uint64_t* quads)
{
    if (points) *points = m ? m->points.size() : 0;
    if (tris) *tris = m ? m->tris.size() : 0;
    if (quads) *quads = m ? m->quads.size() : 0;
}

extern "C" const float* uv_mesh_points(const UvMesh* m)
{
    return m && !m->points.empty() ? m->points[0].asPointer() : nullptr;
}

extern "C" const float* uv_mesh_normals(const UvMesh* m)
{
    return m && !m->normals.empty() ? m->normals[0].asPointer() : nullptr;
}

extern "C" const uint32_t* uv_mesh_tris(const UvMesh* m)
{
    return m && !m->tris.empty() ? m->tris[0].asPointer() : nullptr;
}

extern "C" const uint32_t* uv_mesh_quads(const UvMesh* m)
{
    return m && !m->quads.empty() ? m->quads[0].asPointer() : nullptr;
}

namespace {

bool finite3(const double* v)
{
    return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]);
}

std::string v3(const Vec3d& v)
{
    char b[96];
    std::snprintf(b, sizeof b, "%g,%g,%g", v[0], v[1], v[2]);
    return b;
}

}  // namespace

extern "C" UvStatus uv_levelset_render_view(const UvLevelSet* ls, uint32_t width, uint32_t height,
                                            const double* box_lo, const double* box_hi,
                                            const UvCamera* camera, uint8_t* rgb)
{
    return uvshim::guard([&] {
        UV_REQUIRE(ls && rgb, UV_ERR_VALUE, "null argument");
        UV_REQUIRE(width >= 1 && height >= 1 && width <= 16384 && height <= 16384, UV_ERR_VALUE,
                "image size must be between 1x1 and 16384x16384");
        const FloatGrid& g = *ls->grid;
        UV_REQUIRE(g.getGridClass() == GRID_LEVEL_SET || g.getGridClass() == GRID_UNKNOWN,
                UV_ERR_TYPE, "grid " + sq(g.getName()) + " is not a level set");
        const CoordBBox bb = g.evalActiveVoxelBoundingBox();
        UV_REQUIRE(!bb.empty(), UV_ERR_VALUE, "grid " + sq(g.getName()) + " has no active voxels");
        // World bounding box of the active voxels.
        Vec3d lo(std::numeric_limits<double>::max()), hi(-std::numeric_limits<double>::max());
        for (int c = 0; c < 8; ++c) {
            const Vec3d ijk((c & 1) ? bb.max()[0] + 0.5 : bb.min()[0] - 0.5,
                            (c & 2) ? bb.max()[1] + 0.5 : bb.min()[1] - 0.5,
                            (c & 4) ? bb.max()[2] + 0.5 : bb.min()[2] - 0.5);
            const Vec3d w = g.transform().indexToWorld(ijk);
            lo = math::minComponent(lo, w);
            hi = math::maxComponent(hi, w);
        }
        const Vec3d grid_lo = lo, grid_hi = hi;
        if (box_lo && box_hi) {
            // The caller frames the camera (e.g. two grids side by side, same view).
            lo = Vec3d(box_lo[0], box_lo[1], box_lo[2]);
            hi = Vec3d(box_hi[0], box_hi[1], box_hi[2]);
            UV_REQUIRE(std::isfinite(lo.length()) && std::isfinite(hi.length()) && lo[0] <= hi[0] &&
                        lo[1] <= hi[1] && lo[2] <= hi[2],
                    UV_ERR_VALUE, "bad framing box");
        }
        double fov = 2.0 * std::atan(0.5 * 41.2136 / 50.0) * 180.0 / M_PI;  // Houdini's 50 mm
        if (camera && camera->fov_deg != 0.0) {
            fov = camera->fov_deg;
            UV_REQUIRE(std::isfinite(fov) && fov > 1.0 && fov < 170.0, UV_ERR_VALUE,
                    "the field of view must be between 1 and 170 degrees (exclusive), got " +
                        std::to_string(fov));
        }
        const Vec3d center = 0.5 * (lo + hi);
        const double radius = std::max(0.5 * (hi - lo).length(), 1e-12);
        const double aperture = 41.2136;  // 35 mm film back, the lens set by the field of view
        const double tan_h = std::tan(0.5 * fov * M_PI / 180.0);
        const double focal = 0.5 * aperture / tan_h;
        const double tan_v = tan_h * double(height) / double(width);
        const Vec3d dir = Vec3d(0.9, 0.75, 1.3).unit();  // from the front right, above
        // The framing camera: the nearest on that line that sees all eight corners of the box
        // (with a 6% margin): a corner at c (relative to the centre) projects inside the frame
        // when the distance is at least |c·right| / tan_h − c·forward, and likewise vertically.
        const Vec3d fwd = -dir;
        const Vec3d right = fwd.cross(Vec3d(0.0, 1.0, 0.0)).unit();
        const Vec3d up = right.cross(fwd);
        double dist = 1e-3 * radius;
        for (int c = 0; c < 8; ++c) {
            const Vec3d corner((c & 1) ? hi[0] : lo[0], (c & 2) ? hi[1] : lo[1], (c & 4) ? hi[2] : lo[2]);
            const Vec3d rel = corner - center;
            const double need = std::max(std::abs(rel.dot(right)) / tan_h, std::abs(rel.dot(up)) / tan_v);
            dist = std::max(dist, 1.06 * need - rel.dot(fwd));
        }
        Vec3d eye = center + dist * dir, target = center;
        if (camera && camera->has_eye) {
            UV_REQUIRE(finite3(camera->eye), UV_ERR_VALUE, "the camera's eye is not finite");
            eye = Vec3d(camera->eye[0], camera->eye[1], camera->eye[2]);
        }
        if (camera && camera->has_look_at) {
            UV_REQUIRE(finite3(camera->look_at), UV_ERR_VALUE, "the camera's look-at point is not finite");
            target = Vec3d(camera->look_at[0], camera->look_at[1], camera->look_at[2]);
        }
        const Vec3d view = target - eye;
        const double view_len = view.length();
        const double scale = std::max({eye.length(), target.length(), radius});
        UV_REQUIRE(view_len > 1e-9 * scale, UV_ERR_VALUE,
                "the camera's eye (" + v3(eye) + ") and look-at point (" + v3(target) +
                    ") coincide");
        // World +y is up, unless the camera looks (almost) straight up or down.
        const Vec3d up_hint = std::abs(view.unit()[1]) > 0.999 ? Vec3d(0.0, 0.0, -1.0)
                                                             : Vec3d(0.0, 1.0, 0.0);
        // Clipping: from just in front of the eye to beyond the far side of the grid.
        const Vec3d grid_c = 0.5 * (grid_lo + grid_hi);
        const double far = 2.0 * ((grid_c - eye).length() + 0.5 * (grid_hi - grid_lo).length()) +
                           view_len;
        const double near = std::max(1e-9, 1e-5 * far);
        tools::Film film(width, height, tools::Film::RGBA(0.13f, 0.13f, 0.15f, 1.0f));
        tools::PerspectiveCamera cam(film, Vec3R(0.0), eye, focal, aperture, near, far);
        cam.lookAt(target, up_hint);
        PreviewShader shader;
        tools::rayTrace(g, shader, cam, /*pixelSamples=*/1, /*seed=*/0, /*threaded=*/true);
        auto buf = film.convertToBitBuffer<unsigned char>(/*alpha=*/false);
        std::memcpy(rgb, buf.get(), size_t(width) * height * 3);
    });
}
