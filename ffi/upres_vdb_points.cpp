// upres OpenVDB shim, part 1: errors, initialization, file inventory and point data grids.
// The C interface is ffi/upres_vdb.h; every entry point runs inside uvshim::guard.

#include "upres_vdb_common.hpp"

#include <openvdb/points/PointAttribute.h>
#include <openvdb/points/PointConversion.h>
#include <openvdb/points/PointCount.h>
#include <openvdb/points/PointDataGrid.h>
#include <openvdb/tools/PointIndexGrid.h>

#include <algorithm>
#include <array>
#include <memory>
#include <utility>
#include <cmath>
#include <cstring>
#include <mutex>
#include <sstream>

using namespace openvdb;
using points::PointDataGrid;
using points::PointDataTree;
using uvshim::Error;
using uvshim::sq;

namespace {
thread_local std::string g_error;
std::once_flag g_init;
std::string g_version;
}  // namespace

namespace uvshim {

void set_error(const std::string& msg) { g_error = msg; }
void clear_error() { g_error.clear(); }
void init()
{
    std::call_once(g_init, [] {
        openvdb::initialize();
        // Blender (mantaflow) stores its particle flags as int32 with the truncate codec
        // (16-bit storage), a combination OpenVDB supports but does not register itself.
        using BlenderFlags = points::TypedAttributeArray<int32_t, points::TruncateCodec>;
        if (!BlenderFlags::isRegistered()) BlenderFlags::registerType();
        // OpenVDB logs to stderr through log4cplus when built with it; keep it to errors.
        openvdb::logging::setLevel(openvdb::logging::Level::Error);
    });
}

namespace {

static_assert(OPENVDB_ABI_VERSION_NUMBER >= 10, "SkippedArray implements the ABI 10 interface");

/// An attribute array of a type OpenVDB does not know: it keeps the declared type name and the
/// stored bytes without decoding them. Every attribute serializes as TypedAttributeArray does
/// (a byte count, flags, the size and stride, then that many bytes, paged or not), whatever
/// its value type and codec, so reading past it is exact and the rest of the grid reads
/// normally. Its values cannot be read (no accessor) and it cannot be written.
class SkippedArray final : public points::AttributeArray {
public:
    SkippedArray(const NamePair& type, Index n, Index stride, bool constant_stride)
        : mType(type), mSize(n), mStrideOrTotalSize(stride)
    {
        this->setConstantStride(constant_stride);
    }

    AttributeArray::Ptr copy() const override
    {
        auto c = std::make_shared<SkippedArray>(mType, mSize, mStrideOrTotalSize,
                                                this->hasConstantStride());
        c->mIsUniform = mIsUniform;
        c->mFlags = mFlags;
        c->mBytes = mBytes;
        if (mData) {
            c->mData.reset(new char[mBytes]);
            std::memcpy(c->mData.get(), mData.get(), mBytes);
        }
        return c;
    }
    Index size() const override { return mSize; }
    Index stride() const override { return this->hasConstantStride() ? mStrideOrTotalSize : 0; }
    Index dataSize() const override
    {
        if (mIsUniform) return 1;
        return this->hasConstantStride() ? mSize * mStrideOrTotalSize : mStrideOrTotalSize;
    }
    Name valueType() const override { return mType.first; }
    Name codecType() const override { return mType.second; }
    Index valueTypeSize() const override { return 0; }
    Index storageTypeSize() const override { return 0; }
    bool valueTypeIsFloatingPoint() const override { return false; }
    bool valueTypeIsClass() const override { return false; }
    bool valueTypeIsVector() const override { return false; }
    bool valueTypeIsQuaternion() const override { return false; }
    bool valueTypeIsMatrix() const override { return false; }
    size_t memUsage() const override { return sizeof(*this) + (mData ? mBytes : 0); }
    size_t memUsageIfLoaded() const override { return sizeof(*this) + mBytes; }
    const NamePair& type() const override { return mType; }
    bool isUniform() const override { return mIsUniform; }
    void expand(bool) override { unsupported("expanded"); }
    void collapse() override { unsupported("collapsed"); }
    bool compact() override { return false; }

    void read(std::istream& is) override
    {
        this->readMetadata(is);
        this->readBuffers(is);
    }
    void write(std::ostream&, bool) const override { unsupported("written"); }
    void write(std::ostream&) const override { unsupported("written"); }

    void readMetadata(std::istream& is) override
    {
        Index64 bytes = 0;
        is.read(reinterpret_cast<char*>(&bytes), sizeof(Index64));
        uint8_t flags = 0, serialization = 0;
        is.read(reinterpret_cast<char*>(&flags), sizeof(uint8_t));
        is.read(reinterpret_cast<char*>(&serialization), sizeof(uint8_t));
        Index size = 0;
        is.read(reinterpret_cast<char*>(&size), sizeof(Index));
        UV_REQUIRE(is.good(), UV_ERR_CORRUPT, "truncated attribute " + mType.first + "_" + mType.second);
        // The layout flags TypedAttributeArray knows; others would change the layout.
        UV_REQUIRE(serialization <= (WRITESTRIDED | WRITEUNIFORM | WRITEMEMCOMPRESS | WRITEPAGED),
                UV_ERR_CORRUPT,
                "attribute of type " + mType.first + "_" + mType.second +
                    ": unknown serialization flags");
        // The count includes the flags (2 bytes) and the size (4 bytes).
        UV_REQUIRE(bytes >= 6, UV_ERR_CORRUPT, "attribute of type " + mType.first + "_" +
                mType.second + ": bad byte count");
        mBytes = size_t(bytes - 6);
        mFlags = uint8_t(flags & ~PARTIALREAD);
        mSize = size;
        mIsUniform = serialization & WRITEUNIFORM;
        mUsePagedRead = serialization & WRITEPAGED;
        if (serialization & WRITESTRIDED) {
            Index stride = 0;
            is.read(reinterpret_cast<char*>(&stride), sizeof(Index));
            mStrideOrTotalSize = stride;
        } else {
            mStrideOrTotalSize = 1;
        }
    }
    void writeMetadata(std::ostream&, bool, bool) const override { unsupported("written"); }

    void readBuffers(std::istream& is) override
    {
        UV_REQUIRE(!mUsePagedRead, UV_ERR_CORRUPT, "paged attribute read without pages");
        // A Blosc flag byte precedes non-uniform data; compressed or not, the bytes are kept
        // as stored (they are never decoded).
        if (!mIsUniform) {
            uint8_t blosc = 0;
            is.read(reinterpret_cast<char*>(&blosc), sizeof(uint8_t));
        }
        mData.reset(new char[mBytes]);
        is.read(mData.get(), std::streamsize(mBytes));
    }
    void writeBuffers(std::ostream&, bool) const override { unsupported("written"); }

    void readPagedBuffers(compression::PagedInputStream& is) override
    {
        if (!mUsePagedRead) {
            if (!is.sizeOnly()) this->readBuffers(is.getInputStream());
            return;
        }
        if (is.sizeOnly()) {
            mPageHandle = is.createHandle(std::streamsize(mBytes));
            return;
        }
        UV_REQUIRE(mPageHandle != nullptr, UV_ERR_CORRUPT, "attribute pages out of order");
        is.read(mPageHandle, std::streamsize(mPageHandle->size()), /*delayed=*/false);
        mData = mPageHandle->read();
        mPageHandle.reset();
        mUsePagedRead = 0;
    }
    void writePagedBuffers(compression::PagedOutputStream&, bool) const override
    {
        unsupported("written");
    }
    void loadData() const override {}
    bool isDataLoaded() const override { return true; }

protected:
    AccessorBasePtr getAccessor() const override
    {
        unsupported("read");
        return {};
    }

private:
    bool isEqual(const AttributeArray& other) const override
    {
        const auto* o = dynamic_cast<const SkippedArray*>(&other);
        return o && o->mType == mType && o->mSize == mSize && o->mBytes == mBytes &&
               (mBytes == 0 || (mData && o->mData && !std::memcmp(mData.get(), o->mData.get(), mBytes)));
    }
    char* dataAsByteArray() override { return mData.get(); }
    const char* dataAsByteArray() const override { return mData.get(); }

    [[noreturn]] void unsupported(const char* what) const
    {
        throw Error(UV_ERR_TYPE, "attribute of type " + mType.first + "_" + mType.second +
                                     ", which this OpenVDB does not know, cannot be " + what);
    }

    NamePair mType;
    Index mSize;
    Index mStrideOrTotalSize;
    size_t mBytes = 0;
    std::unique_ptr<char[]> mData;
};

/// AttributeArray::registerType is protected (for TypedAttributeArray::registerType); a
/// never-instantiated subclass reaches it to register a factory under any name.
struct Registrar : points::AttributeArray {
    static void add(const NamePair& type, FactoryMethod factory)
    {
        points::AttributeArray::registerType(type, factory);
    }
};

/// Factories take no type name, and the registry checks that what a factory creates has the
/// type it was registered for: one factory per registered unknown type, from a fixed table.
constexpr size_t kSkipSlots = 32;
NamePair g_skip_types[kSkipSlots];
size_t g_skip_used = 0;

template <size_t K>
points::AttributeArray::Ptr skip_factory(Index n, Index stride, bool constant_stride,
                                         const Metadata*)
{
    return std::make_shared<SkippedArray>(g_skip_types[K], n, stride, constant_stride);
}

template <size_t... K>
constexpr std::array<points::AttributeArray::FactoryMethod, sizeof...(K)>
skip_factories(std::index_sequence<K...>)
{
    return {&skip_factory<K>...};
}

}  // namespace

/// Registers a skip factory for the type named in OpenVDB's "Cannot create attribute of
/// unregistered type VALUE_CODEC" message. The message joins the two names with '_', which
/// names may contain too: every split is registered (only unregistered pairs). Returns false
/// when the message is not that one or nothing new could be registered.
bool register_skipped_type(const std::string& what)
{
    static std::mutex m;
    static const auto factories = skip_factories(std::make_index_sequence<kSkipSlots>{});
    static const std::string key = "Cannot create attribute of unregistered type ";
    const size_t at = what.find(key);
    if (at == std::string::npos) return false;
    std::string t = what.substr(at + key.size());
    while (!t.empty() && std::isspace(static_cast<unsigned char>(t.back()))) t.pop_back();
    std::lock_guard<std::mutex> lock(m);
    bool added = false;
    for (size_t i = t.find('_'); i != std::string::npos; i = t.find('_', i + 1)) {
        const NamePair pair(t.substr(0, i), t.substr(i + 1));
        if (pair.first.empty() || pair.second.empty()) continue;
        if (points::AttributeArray::isRegistered(pair)) continue;
        if (g_skip_used == kSkipSlots) break;
        g_skip_types[g_skip_used] = pair;
        Registrar::add(pair, factories[g_skip_used]);
        ++g_skip_used;
        added = true;
    }
    return added;
}

bool is_skipped(const points::AttributeArray& array)
{
    return dynamic_cast<const SkippedArray*>(&array) != nullptr;
}

void open_file(io::File& f, const char* path)
{
    UV_REQUIRE(path && *path, UV_ERR_VALUE, "empty file path");
    // Delayed loading (memory mapping) is never used: 10.x crashes on damaged files with it,
    // and a mapped file must not change while grids live.
    f.open(/*delayLoad=*/false);
}

void write_file(const char* path, const GridCPtrVec& grids, const MetaMap& meta)
{
    UV_REQUIRE(path && *path, UV_ERR_VALUE, "empty file path");
    io::File out(path);
    out.setCompression(io::COMPRESS_BLOSC | io::COMPRESS_ACTIVE_MASK);
    out.write(grids, meta);
    out.close();
}

}  // namespace uvshim

extern "C" const char* uv_last_error(void) { return g_error.c_str(); }

extern "C" const char* uv_openvdb_version(void)
{
    static std::once_flag once;
    std::call_once(once, [] {
        std::ostringstream s;
        s << OPENVDB_LIBRARY_VERSION_STRING << " (ABI " << OPENVDB_ABI_VERSION_NUMBER << ")";
        g_version = s.str();
    });
    return g_version.c_str();
}

namespace {

const char* class_name(GridClass c)
{
    switch (c) {
    case GRID_LEVEL_SET: return "level set";
    case GRID_FOG_VOLUME: return "fog volume";
    case GRID_STAGGERED: return "staggered";
    default: return "unknown";
    }
}

UvAttrKind kind_of(const std::string& value_type, Index stride, bool skipped)
{
    if (skipped) return UV_ATTR_SKIPPED;
    if (stride != 1) return UV_ATTR_OTHER;
    if (value_type == "float" || value_type == "double") return UV_ATTR_FLOAT;
    if (value_type == "vec3s" || value_type == "vec3d") return UV_ATTR_VEC3F;
    if (value_type == "int32") return UV_ATTR_INT32;
    if (value_type == "int64") return UV_ATTR_INT64;
    return UV_ATTR_OTHER;
}

std::string grid_list(const GridPtrVec& grids)
{
    std::string s;
    for (const auto& g : grids) {
        if (!s.empty()) s += ", ";
        s += sq(g->getName()) + " (" + g->type() + ")";
    }
    return s.empty() ? "none" : s;
}

/// Checks the internal consistency of a point grid read from an untrusted file: voxel offsets
/// non-decreasing and ending at the leaf's point count, every attribute array as long as the
/// leaf has points, one attribute layout for all leaves. Returns the total point count.
uint64_t validate_points(const PointDataGrid& grid)
{
    const std::string gname = sq(grid.getName());
    uint64_t total = 0;
    const points::AttributeSet::Descriptor* first = nullptr;
    for (auto leaf = grid.tree().cbeginLeaf(); leaf; ++leaf) {
        uint64_t prev = 0;
        for (Index i = 0; i < PointDataTree::LeafNodeType::SIZE; ++i) {
            const uint64_t v = leaf->getValue(i);
            UV_REQUIRE(v >= prev, UV_ERR_CORRUPT,
                    "grid " + gname + ": point offsets of a leaf decrease (damaged file)");
            prev = v;
        }
        const uint64_t n = leaf->pointCount();
        UV_REQUIRE(prev == n, UV_ERR_CORRUPT, "grid " + gname + ": inconsistent point offsets");
        const auto& set = leaf->attributeSet();
        const auto& desc = set.descriptor();
        if (!first) first = &desc;
        UV_REQUIRE(desc.size() == first->size(), UV_ERR_CORRUPT,
                "grid " + gname + ": leaves have different attribute layouts");
        for (size_t a = 0; a < set.size(); ++a) {
            const points::AttributeArray* arr = set.getConst(a);
            UV_REQUIRE(arr != nullptr, UV_ERR_CORRUPT, "grid " + gname + ": missing attribute array");
            UV_REQUIRE(arr->size() == n, UV_ERR_CORRUPT,
                    "grid " + gname + ": an attribute array has " + std::to_string(arr->size()) +
                        " values for " + std::to_string(n) + " points (damaged file)");
        }
        total += n;
    }
    return total;
}

/// The attribute descriptor of a grid (the first leaf's), or null for a grid without leaves.
const points::AttributeSet::Descriptor* descriptor(const PointDataGrid& grid)
{
    auto leaf = grid.tree().cbeginLeaf();
    if (!leaf) return nullptr;
    return &leaf->attributeSet().descriptor();
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// File inventory

extern "C" UvStatus uv_file_open(const char* path, UvFile** out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(out != nullptr, UV_ERR_VALUE, "null output handle");
        *out = nullptr;
        auto grids = uvshim::read_tolerant([&] {
            io::File f(path ? path : "");
            uvshim::open_file(f, path);
            auto g = f.getGrids();
            f.close();
            return g;
        });
        auto* h = new UvFile;
        h->grids = *grids;
        *out = h;
    });
}

extern "C" void uv_file_free(UvFile* file) { delete file; }

extern "C" size_t uv_file_grid_count(const UvFile* file) { return file ? file->grids.size() : 0; }

extern "C" UvStatus uv_file_grid_info(const UvFile* cfile, size_t index, UvGridInfo* out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(cfile && out, UV_ERR_VALUE, "null argument");
        UV_REQUIRE(index < cfile->grids.size(), UV_ERR_VALUE, "grid index out of range");
        auto* file = const_cast<UvFile*>(cfile);
        const GridBase& g = *file->grids[index];
        std::memset(out, 0, sizeof(*out));
        // Keep the strings alive in the handle (the vector may reallocate: reserve first).
        file->strings.reserve(file->strings.size() + 4);
        file->strings.push_back(g.getName());
        out->name = file->strings.back().c_str();
        file->strings.push_back(g.type());
        out->type = file->strings.back().c_str();
        out->grid_class = class_name(g.getGridClass());
        file->strings.push_back(g.valueType());
        out->value_type = file->strings.back().c_str();
        const Vec3d vs = g.transform().voxelSize();
        const Vec3d o = g.transform().indexToWorld(Vec3d(0.0));
        for (int k = 0; k < 3; ++k) {
            out->voxel_size[k] = vs[k];
            out->origin[k] = o[k];
        }
        out->linear = g.transform().isLinear() ? 1 : 0;
        out->active_voxels = g.activeVoxelCount();
        const CoordBBox bb = g.evalActiveVoxelBoundingBox();
        for (int k = 0; k < 3; ++k) {
            out->bbox_min[k] = bb.min()[k];
            out->bbox_max[k] = bb.max()[k];
        }
        out->memory_bytes = g.memUsage();
        if (const auto* pg = dynamic_cast<const PointDataGrid*>(&g)) {
            out->is_points = 1;
            out->point_count = points::pointCount(pg->tree());
            if (const auto* d = descriptor(*pg)) out->attribute_count = uint32_t(d->size());
        } else if (const auto* fg = dynamic_cast<const FloatGrid*>(&g)) {
            out->is_float = 1;
            out->background = fg->background();
        }
    });
}

extern "C" UvStatus uv_file_attr_info(const UvFile* cfile, size_t index, size_t attr,
                                      UvAttrInfo* out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(cfile && out, UV_ERR_VALUE, "null argument");
        UV_REQUIRE(index < cfile->grids.size(), UV_ERR_VALUE, "grid index out of range");
        auto* file = const_cast<UvFile*>(cfile);
        const auto* pg = dynamic_cast<const PointDataGrid*>(file->grids[index].get());
        UV_REQUIRE(pg != nullptr, UV_ERR_TYPE, "not a point data grid");
        const auto* d = descriptor(*pg);
        UV_REQUIRE(d && attr < d->size(), UV_ERR_VALUE, "attribute index out of range");
        std::string name;
        for (const auto& kv : d->map()) {
            if (kv.second == attr) name = kv.first;
        }
        const NamePair& t = d->type(attr);
        Index stride = 1;
        bool skipped = false;
        if (auto leaf = pg->tree().cbeginLeaf()) {
            stride = leaf->constAttributeArray(attr).stride();
            skipped = uvshim::is_skipped(leaf->constAttributeArray(attr));
        }
        file->attr_strings.emplace_back();
        auto& keep = file->attr_strings.back();
        keep = {name, t.first, t.second};
        out->name = keep[0].c_str();
        out->value_type = keep[1].c_str();
        out->codec = keep[2].c_str();
        out->kind = kind_of(t.first, stride, skipped);
    });
}

// ---------------------------------------------------------------------------------------------
// Point data grids

struct UvPoints {
    PointDataGrid::Ptr grid;
    std::string name;
    std::string path;
    uint64_t count = 0;
    std::string type_tmp;
    std::vector<std::vector<std::string>> attr_strings;  // keeps uv_points_attr_info's alive
};

extern "C" UvStatus uv_points_read(const char* path, const char* grid, UvPoints** out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(out != nullptr, UV_ERR_VALUE, "null output handle");
        *out = nullptr;
        io::File f(path ? path : "");
        uvshim::open_file(f, path);
        auto meta = f.readAllGridMetadata();
        std::string name;
        if (grid && *grid) {
            name = grid;
            GridBase::Ptr found;
            for (const auto& g : *meta) {
                if (g->getName() == name) {
                    found = g;
                    break;
                }
            }
            UV_REQUIRE(found != nullptr, UV_ERR_KEY,
                    "no grid named " + sq(name) + " (grids: " + grid_list(*meta) + ")");
            UV_REQUIRE(found->isType<PointDataGrid>(), UV_ERR_TYPE,
                    "grid " + sq(name) + " is a " + found->type() +
                        ", not a point data grid (PointDataGrid)");
        } else {
            for (const auto& g : *meta) {
                if (g->isType<PointDataGrid>()) {
                    name = g->getName();
                    break;
                }
            }
            const bool any = std::any_of(meta->begin(), meta->end(), [](const GridBase::Ptr& g) {
                return g->isType<PointDataGrid>();
            });
            UV_REQUIRE(any, UV_ERR_KEY,
                    "the file has no point data grid (grids: " + grid_list(*meta) + ")");
        }
        f.close();
        auto base = uvshim::read_tolerant([&] {
            io::File g(path ? path : "");
            uvshim::open_file(g, path);
            auto grid = g.readGrid(name);
            g.close();
            return grid;
        });
        auto pg = gridPtrCast<PointDataGrid>(base);
        UV_REQUIRE(pg != nullptr, UV_ERR_TYPE, "grid " + sq(name) + " is not a point data grid");
        const uint64_t count = validate_points(*pg);
        if (count > 0) {
            const auto* d = descriptor(*pg);
            const size_t p = d ? d->find("P") : points::AttributeSet::INVALID_POS;
            UV_REQUIRE(p != points::AttributeSet::INVALID_POS, UV_ERR_KEY,
                    "grid " + sq(name) + " has no position attribute 'P'");
            const std::string t = d->valueType(p);
            UV_REQUIRE(!uvshim::is_skipped(pg->tree().cbeginLeaf()->constAttributeArray(p)),
                    UV_ERR_TYPE,
                    "grid " + sq(name) + ": attribute 'P' has the type " + d->type(p).first + "_" +
                        d->type(p).second + ", which this OpenVDB does not know");
            UV_REQUIRE(t == "vec3s", UV_ERR_TYPE,
                    "grid " + sq(name) + ": attribute 'P' has type " + t + ", expected vec3s");
        }
        auto* h = new UvPoints;
        h->grid = pg;
        h->name = name;
        h->path = path;
        h->count = count;
        *out = h;
    });
}

extern "C" void uv_points_free(UvPoints* points) { delete points; }

extern "C" const char* uv_points_grid_name(const UvPoints* p) { return p ? p->name.c_str() : ""; }

extern "C" uint64_t uv_points_count(const UvPoints* p) { return p ? p->count : 0; }

extern "C" UvAttrKind uv_points_attr_kind(const UvPoints* cp, const char* name,
                                          const char** type_name)
{
    if (type_name) *type_name = "";
    if (!cp || !name) return UV_ATTR_NONE;
    auto* p = const_cast<UvPoints*>(cp);
    auto leaf = p->grid->tree().cbeginLeaf();
    if (!leaf) return UV_ATTR_NONE;
    const auto& d = leaf->attributeSet().descriptor();
    const size_t pos = d.find(name);
    if (pos == points::AttributeSet::INVALID_POS) return UV_ATTR_NONE;
    p->type_tmp = d.valueType(pos);
    if (type_name) *type_name = p->type_tmp.c_str();
    const auto& array = leaf->constAttributeArray(pos);
    return kind_of(p->type_tmp, array.stride(), uvshim::is_skipped(array));
}

extern "C" double uv_points_voxel_size(const UvPoints* p)
{
    return p ? p->grid->transform().voxelSize()[0] : 0.0;
}

extern "C" size_t uv_points_attr_count(const UvPoints* p)
{
    if (!p) return 0;
    const auto* d = descriptor(*p->grid);
    return d ? d->size() : 0;
}

extern "C" UvStatus uv_points_attr_info(const UvPoints* cp, size_t attr, UvAttrInfo* out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(cp && out, UV_ERR_VALUE, "null argument");
        auto* p = const_cast<UvPoints*>(cp);
        const auto* d = descriptor(*p->grid);
        UV_REQUIRE(d && attr < d->size(), UV_ERR_VALUE, "attribute index out of range");
        std::string name;
        for (const auto& kv : d->map()) {
            if (kv.second == attr) name = kv.first;
        }
        const NamePair& t = d->type(attr);
        const auto& array = p->grid->tree().cbeginLeaf()->constAttributeArray(attr);
        p->attr_strings.push_back({name, t.first, t.second});
        const auto& keep = p->attr_strings.back();
        out->name = keep[0].c_str();
        out->value_type = keep[1].c_str();
        out->codec = keep[2].c_str();
        out->kind = kind_of(t.first, array.stride(), uvshim::is_skipped(array));
    });
}

namespace {

/// Calls `f(leaf, position of the attribute, output offset)` for every leaf.
template <typename F>
void for_leaves(const UvPoints& p, const char* attr, F&& f)
{
    uint64_t offset = 0;
    for (auto leaf = p.grid->tree().cbeginLeaf(); leaf; ++leaf) {
        const size_t pos = leaf->attributeSet().descriptor().find(attr);
        UV_REQUIRE(pos != points::AttributeSet::INVALID_POS, UV_ERR_KEY,
                "grid " + sq(p.name) + " has no attribute " + sq(attr));
        f(*leaf, pos, offset);
        offset += leaf->pointCount();
    }
}

template <typename T, typename Out>
void copy_attr(const UvPoints& p, const char* name, Out* out, uint64_t n)
{
    UV_REQUIRE(n == p.count, UV_ERR_VALUE, "output array length does not match the point count");
    for_leaves(p, name, [&](const PointDataTree::LeafNodeType& leaf, size_t pos, uint64_t offset) {
        points::AttributeHandle<T> h(leaf.constAttributeArray(pos));
        for (auto it = leaf.beginIndexAll(); it; ++it) {
            const uint64_t k = offset + *it;
            const T v = h.get(*it);
            if constexpr (std::is_arithmetic<T>::value) {
                out[k] = static_cast<Out>(v);
            } else {
                out[3 * k + 0] = static_cast<Out>(v[0]);
                out[3 * k + 1] = static_cast<Out>(v[1]);
                out[3 * k + 2] = static_cast<Out>(v[2]);
            }
        }
    });
}

}  // namespace

extern "C" UvStatus uv_points_positions(const UvPoints* p, float* xyz, uint64_t n)
{
    return uvshim::guard([&] {
        UV_REQUIRE(p && (xyz || n == 0), UV_ERR_VALUE, "null argument");
        UV_REQUIRE(n == p->count, UV_ERR_VALUE, "output array length does not match the point count");
        const math::Transform& xf = p->grid->transform();
        for_leaves(*p, "P", [&](const PointDataTree::LeafNodeType& leaf, size_t pos, uint64_t offset) {
            points::AttributeHandle<Vec3f> h(leaf.constAttributeArray(pos));
            for (auto it = leaf.beginIndexAll(); it; ++it) {
                const Vec3d w = xf.indexToWorld(it.getCoord().asVec3d() + Vec3d(h.get(*it)));
                const uint64_t k = offset + *it;
                xyz[3 * k + 0] = float(w[0]);
                xyz[3 * k + 1] = float(w[1]);
                xyz[3 * k + 2] = float(w[2]);
            }
        });
    });
}

extern "C" UvStatus uv_points_attr_float(const UvPoints* p, const char* name, uint32_t comps,
                                         float* out, uint64_t n)
{
    return uvshim::guard([&] {
        UV_REQUIRE(p && name && (out || n == 0), UV_ERR_VALUE, "null argument");
        const char* tn = nullptr;
        const UvAttrKind k = uv_points_attr_kind(p, name, &tn);
        UV_REQUIRE(k != UV_ATTR_NONE || p->count == 0, UV_ERR_KEY,
                "grid " + sq(p->name) + " has no attribute " + sq(name));
        if (p->count == 0) return;
        UV_REQUIRE(k != UV_ATTR_SKIPPED, UV_ERR_TYPE,
                "grid " + sq(p->name) + ": attribute " + sq(name) +
                    " has a type or codec this OpenVDB does not know");
        const std::string t = tn;
        if (comps == 1) {
            UV_REQUIRE(k == UV_ATTR_FLOAT, UV_ERR_TYPE,
                    "grid " + sq(p->name) + ": attribute " + sq(name) + " has type " + t +
                        ", expected a float");
            if (t == "double") copy_attr<double>(*p, name, out, n);
            else copy_attr<float>(*p, name, out, n);
        } else if (comps == 3) {
            UV_REQUIRE(k == UV_ATTR_VEC3F, UV_ERR_TYPE,
                    "grid " + sq(p->name) + ": attribute " + sq(name) + " has type " + t +
                        ", expected a 3-vector of floats (vec3s)");
            if (t == "vec3d") copy_attr<Vec3d>(*p, name, out, n);
            else copy_attr<Vec3f>(*p, name, out, n);
        } else {
            throw Error(UV_ERR_VALUE, "comps must be 1 or 3");
        }
    });
}

extern "C" UvStatus uv_points_attr_int(const UvPoints* p, const char* name, int64_t* out,
                                       uint64_t n)
{
    return uvshim::guard([&] {
        UV_REQUIRE(p && name && (out || n == 0), UV_ERR_VALUE, "null argument");
        const char* tn = nullptr;
        const UvAttrKind k = uv_points_attr_kind(p, name, &tn);
        UV_REQUIRE(k != UV_ATTR_NONE || p->count == 0, UV_ERR_KEY,
                "grid " + sq(p->name) + " has no attribute " + sq(name));
        if (p->count == 0) return;
        UV_REQUIRE(k != UV_ATTR_SKIPPED, UV_ERR_TYPE,
                "grid " + sq(p->name) + ": attribute " + sq(name) +
                    " has a type or codec this OpenVDB does not know");
        UV_REQUIRE(k == UV_ATTR_INT32 || k == UV_ATTR_INT64, UV_ERR_TYPE,
                "grid " + sq(p->name) + ": attribute " + sq(name) + " has type " +
                    std::string(tn) + ", expected int32 or int64");
        if (k == UV_ATTR_INT32) copy_attr<int32_t>(*p, name, out, n);
        else copy_attr<int64_t>(*p, name, out, n);
    });
}

namespace {

template <typename T, typename In>
void populate(PointDataTree& tree, const tools::PointIndexTree& index, const std::string& name,
              const In* data, uint64_t n)
{
    std::vector<T> v(n);
    for (uint64_t i = 0; i < n; ++i) {
        if constexpr (std::is_arithmetic<T>::value) {
            v[i] = static_cast<T>(data[i]);
        } else {
            v[i] = T(data[3 * i], data[3 * i + 1], data[3 * i + 2]);
        }
    }
    points::appendAttribute<T>(tree, name);
    points::populateAttribute<PointDataTree, tools::PointIndexTree, points::PointAttributeVector<T>>(
        tree, index, name, points::PointAttributeVector<T>(v));
}

PointDataGrid::Ptr read_first_points(const char* path)
{
    io::File f(path ? path : "");
    uvshim::open_file(f, path);
    auto grids = f.getGrids();
    f.close();
    for (auto& g : *grids) {
        if (auto pg = gridPtrCast<PointDataGrid>(g)) return pg;
    }
    throw Error(UV_ERR_KEY, "no point data grid");
}

}  // namespace

extern "C" UvStatus uv_points_write(const char* path, const UvPointsOut* d, double* voxel_size_out)
{
    return uvshim::guard([&] {
        UV_REQUIRE(d != nullptr, UV_ERR_VALUE, "null description");
        UV_REQUIRE(d->positions || d->count == 0, UV_ERR_VALUE, "null positions");
        const uint64_t n = d->count;
        std::vector<Vec3f> pos(n);
        for (uint64_t i = 0; i < n; ++i) {
            pos[i] = Vec3f(d->positions[3 * i], d->positions[3 * i + 1], d->positions[3 * i + 2]);
            UV_REQUIRE(std::isfinite(pos[i][0]) && std::isfinite(pos[i][1]) && std::isfinite(pos[i][2]),
                    UV_ERR_VALUE, "position " + std::to_string(i) + " is not finite");
        }
        const points::PointAttributeVector<Vec3f> wrapper(pos);
        double vs = d->voxel_size;
        if (!(vs > 0.0)) {
            const uint32_t ppv = d->points_per_voxel ? d->points_per_voxel : 8;
            vs = n > 0 ? double(points::computeVoxelSize(wrapper, ppv)) : 0.1;
        }
        UV_REQUIRE(std::isfinite(vs) && vs > 0.0, UV_ERR_VALUE, "invalid voxel size");
        math::Transform::Ptr xf = math::Transform::createLinearTransform(vs);
        xf->postTranslate(Vec3d(d->translation[0], d->translation[1], d->translation[2]));
        auto index = tools::createPointIndexGrid<tools::PointIndexGrid>(wrapper, *xf);
        PointDataGrid::Ptr grid;
        switch (d->codec) {
        case UV_POS_NULL:
            grid = points::createPointDataGrid<points::NullCodec, PointDataGrid>(*index, wrapper, *xf);
            break;
        case UV_POS_FXPT8:
            grid = points::createPointDataGrid<points::FixedPointCodec<true, points::PositionRange>,
                                               PointDataGrid>(*index, wrapper, *xf);
            break;
        default:
            grid = points::createPointDataGrid<points::FixedPointCodec<false, points::PositionRange>,
                                               PointDataGrid>(*index, wrapper, *xf);
            break;
        }
        std::vector<std::string> names{"P"};
        for (size_t a = 0; a < d->attr_count; ++a) {
            const UvAttrIn& in = d->attrs[a];
            UV_REQUIRE(in.name && *in.name, UV_ERR_VALUE, "attribute without a name");
            const std::string name = in.name;
            UV_REQUIRE(std::find(names.begin(), names.end(), name) == names.end(), UV_ERR_VALUE,
                    "attribute " + sq(name) + " given twice");
            names.push_back(name);
            UV_REQUIRE(in.data || n == 0, UV_ERR_VALUE, "attribute " + sq(name) + " has no data");
            auto& tree = grid->tree();
            const auto& itree = index->tree();
            switch (in.kind) {
            case UV_ATTR_FLOAT: populate<float>(tree, itree, name, static_cast<const float*>(in.data), n); break;
            case UV_ATTR_VEC3F: populate<Vec3f>(tree, itree, name, static_cast<const float*>(in.data), n); break;
            case UV_ATTR_INT32: populate<int32_t>(tree, itree, name, static_cast<const int32_t*>(in.data), n); break;
            case UV_ATTR_INT64: populate<int64_t>(tree, itree, name, static_cast<const int64_t*>(in.data), n); break;
            default: throw Error(UV_ERR_VALUE, "attribute " + sq(name) + ": unsupported kind");
            }
        }
        grid->setName(d->grid_name && *d->grid_name ? d->grid_name : "points");
        for (size_t m = 0; m < d->meta_count; ++m) {
            UV_REQUIRE(d->meta[m].key && *d->meta[m].key && d->meta[m].value, UV_ERR_VALUE,
                    "metadata entry without key or value");
            grid->insertMeta(d->meta[m].key, StringMetadata(d->meta[m].value));
        }
        uvshim::write_file(path, GridCPtrVec{grid}, MetaMap());
        if (voxel_size_out) *voxel_size_out = vs;
    });
}

extern "C" UvStatus uv_points_rename_attribute(const char* path, const char* name,
                                               const char* new_name, const char* out_path)
{
    return uvshim::guard([&] {
        UV_REQUIRE(name && new_name, UV_ERR_VALUE, "null name");
        auto g = read_first_points(path);
        points::renameAttribute(g->tree(), name, new_name);
        uvshim::write_file(out_path, GridCPtrVec{g}, MetaMap());
    });
}

extern "C" UvStatus uv_points_add_vec3i_attribute(const char* path, const char* name,
                                                  const char* out_path)
{
    return uvshim::guard([&] {
        UV_REQUIRE(name != nullptr, UV_ERR_VALUE, "null name");
        auto g = read_first_points(path);
        points::appendAttribute<Vec3i>(g->tree(), name, Vec3i(1, 2, 3));
        uvshim::write_file(out_path, GridCPtrVec{g}, MetaMap());
    });
}

extern "C" UvStatus uv_points_add_unregistered_attribute(const char* path, const char* name,
                                                         const char* out_path)
{
    return uvshim::guard([&] {
        UV_REQUIRE(name != nullptr, UV_ERR_VALUE, "null name");
        using Fxpt16 = points::TypedAttributeArray<float, points::FixedPointCodec<false, points::PositionRange>>;
        if (!Fxpt16::isRegistered()) Fxpt16::registerType();
        auto g = read_first_points(path);
        points::appendAttribute(g->tree(), name, Fxpt16::attributeType());
        for (auto leaf = g->tree().beginLeaf(); leaf; ++leaf) {
            points::AttributeWriteHandle<float> h(leaf->attributeArray(name));
            for (auto it = leaf->beginIndexAll(); it; ++it) h.set(*it, 0.5f);
        }
        uvshim::write_file(out_path, GridCPtrVec{g}, MetaMap());
    });
}
