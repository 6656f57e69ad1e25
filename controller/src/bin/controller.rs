//! `controller`: a thin wrapper over [`controller::cli`].

fn main() {
    std::process::exit(controller::cli::main_with_args(std::env::args_os()));
}
