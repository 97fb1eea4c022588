//! The `upres` command-line program; see `upres --help` and the README.

fn main() -> std::process::ExitCode {
    upres::cli::main()
}
