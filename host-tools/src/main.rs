//! The `eomap` command. See `eomap --help` and the README; the subcommands live in `eomap_tools::cli`.

fn main() -> std::process::ExitCode {
    eomap_tools::cli::main()
}
