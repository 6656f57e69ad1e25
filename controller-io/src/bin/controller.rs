//! `controller`: a thin wrapper over [`controller_io::cli`].

fn main() {
    std::process::exit(controller_io::cli::main_with_args(std::env::args_os()));
}
