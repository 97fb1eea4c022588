// Shared internals of the two shim translation units (not part of the C interface).
#pragma once

#include "upres_vdb.h"

#include <openvdb/openvdb.h>
#include <openvdb/points/AttributeArray.h>

#include <new>
#include <stdexcept>
#include <string>
#include <vector>

namespace uvshim {

/// An error raised by the shim itself, with its status.
struct Error : std::runtime_error {
    UvStatus status;
    Error(UvStatus s, const std::string& m) : std::runtime_error(m), status(s) {}
};

void set_error(const std::string& msg);
void clear_error();
/// openvdb::initialize() exactly once.
void init();

/// Runs `f`, turning every exception into a status and the thread's last error.
template <typename F>
UvStatus guard(F&& f) noexcept
{
    try {
        clear_error();
        init();
        f();
        return UV_OK;
    } catch (const Error& e) {
        set_error(e.what());
        return e.status;
    } catch (const openvdb::IoError& e) {
        set_error(e.what());
        return UV_ERR_IO;
    } catch (const openvdb::TypeError& e) {
        set_error(e.what());
        return UV_ERR_TYPE;
    } catch (const openvdb::ValueError& e) {
        set_error(e.what());
        return UV_ERR_VALUE;
    } catch (const openvdb::Exception& e) {
        // RuntimeError ("Expected to decompress ..."), KeyError ("Map ... is not registered"),
        // LookupError ("Grid type ... is not registered"), ...: damaged files.
        set_error(e.what());
        return UV_ERR_CORRUPT;
    } catch (const std::bad_alloc&) {
        set_error("out of memory (a size in the file is probably bogus)");
        return UV_ERR_MEMORY;
    } catch (const std::length_error& e) {
        set_error(std::string("bogus size: ") + e.what());
        return UV_ERR_MEMORY;
    } catch (const std::exception& e) {
        set_error(e.what());
        return UV_ERR_OTHER;
    } catch (...) {
        set_error("unknown C++ exception");
        return UV_ERR_OTHER;
    }
}

/// Throws Error(status, msg) when `cond` is false; `msg` is only built then (it may be costly,
/// and checks run per voxel / per point).
#define UV_REQUIRE(cond, status, msg)                                                        \
    do {                                                                                     \
        if (!(cond)) throw ::uvshim::Error((status), (msg));                                 \
    } while (0)

inline std::string sq(const std::string& s) { return "'" + s + "'"; }

/// Registers a skip factory for the attribute type named by an OpenVDB "unregistered type"
/// message (see upres_vdb_points.cpp); false when there is nothing to register.
bool register_skipped_type(const std::string& what);

/// True when `array` is of a type OpenVDB does not know, read past (not decoded).
bool is_skipped(const openvdb::points::AttributeArray& array);

/// Runs a read `f`, and when it fails on a point attribute of a type OpenVDB does not know,
/// registers a skip factory for that type and reads again (a few types per file at most).
template <typename F>
auto read_tolerant(F&& f) -> decltype(f())
{
    for (int attempt = 0;; ++attempt) {
        try {
            return f();
        } catch (const openvdb::LookupError& e) {
            if (attempt >= 32 || !register_skipped_type(e.what())) throw;
        }
    }
}

/// Opens `path` for reading with delayed loading off.
void open_file(openvdb::io::File& f, const char* path);

/// Writes grids to `path` with Blosc compression.
void write_file(const char* path, const openvdb::GridCPtrVec& grids,
                const openvdb::MetaMap& meta);

}  // namespace uvshim

struct UvFile {
    openvdb::GridPtrVec grids;
    std::vector<std::string> strings;  // keeps the C strings handed out alive
    std::vector<std::vector<std::string>> attr_strings;
    std::string report;
};

struct UvLevelSet {
    openvdb::FloatGrid::Ptr grid;
    std::string name;
    std::string report;
};
