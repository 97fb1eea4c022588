//! PLY particle files: coarse input frames and up-resed surface frames.
//!
//! # Reading
//!
//! ASCII, `binary_little_endian` and `binary_big_endian` files are accepted. The header
//! (`header`) is read line by line with a bound on its size; its names and numbers are checked
//! before anything is allocated. The payload (`read`) is decoded in bulk, only the requested
//! properties of element `vertex`, after the declared sizes are checked against the file size.
//! Elements other than `vertex` are skipped; elements after it are not read at all.
//!
//! Every malformed input — truncated at any byte, garbage, wrong types, a header that claims
//! more data than the file holds — is reported as an [`IoError`](super::IoError) naming the
//! file; nothing here panics on bad input.
//!
//! Values are not checked for NaN or infinity here; that is the engine's job.
//!
//! # Writing
//!
//! Output (`write`) is always `binary_little_endian`, written atomically (see
//! [`write_atomic`](super::atomic::write_atomic)).

mod header;
mod read;
mod write;

pub use read::{read_coarse_ply, read_surface_ply};
pub use write::{write_coarse_ply, write_surface_ply};

#[cfg(test)]
mod tests;
