//! VDB read and write failures as CLI errors, and the check that a file is a `.vdb`.

use crate::cli::error::{CliError, Exit};
use crate::vdb::shim;
use crate::vdb::worker::ReadError;
use crate::vdb::{self as bridge, WriteError};
use std::path::Path;

/// A read failure as a CLI error (66 missing, 65 unusable or damaged, 70 internal).
pub(crate) fn read_err(e: ReadError) -> CliError {
    let exit = match &e {
        ReadError::Missing(_) | ReadError::Os(_) => Exit::NoInput,
        ReadError::Unusable(_) | ReadError::Corrupt(_) => Exit::DataErr,
        ReadError::Internal(_) => Exit::Software,
    };
    CliError::new(exit, e)
}

/// A write failure as a CLI error (73 cannot create, 74 I/O, 70 for data OpenVDB refused).
pub(crate) fn write_err(e: WriteError) -> CliError {
    match e {
        WriteError::Io(e) => CliError::write(e),
        WriteError::Vdb(v) => {
            let exit = match v.status {
                shim::Status::Io => Exit::CantCreat,
                _ => Exit::Software,
            };
            CliError::new(exit, v)
        }
    }
}

/// An error unless `p` names a `.vdb` file (`flag` is the option or command given it).
pub(crate) fn require_vdb(p: &Path, flag: &str) -> Result<(), CliError> {
    if bridge::is_vdb(p) {
        Ok(())
    } else {
        Err(CliError::usage(format!(
            "{flag} {}: expected a .vdb file",
            p.display()
        )))
    }
}
