//! `hil scenarios`: the built-in scenarios.

use anyhow::Result;

pub fn run() -> Result<i32> {
    for (n, d) in crate::scenario::BUILTIN {
        println!("{n:<10} {d}");
    }
    Ok(0)
}
