//! The `drape` binary: everything is in the library's `cli` module.

fn main() -> std::process::ExitCode {
    drape::cli::main()
}
