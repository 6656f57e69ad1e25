//! `hil scenarios`: the built-in scenarios, and the laws `--laws` takes.

use anyhow::Result;
use controller::laws::LAWS;

pub fn run() -> Result<i32> {
    for b in hil::runs::scenario::BUILTIN {
        println!("{:<10} {}", b.name, b.description());
    }
    println!("\nlaws (hil run --laws, controller --law):");
    for l in LAWS {
        println!("{:<18} {}", l.name, l.description);
    }
    Ok(0)
}
