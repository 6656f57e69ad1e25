//! The CiA 402 power state machine against an independent reading of the profile: Python
//! `canopen`'s `State402` (the tables its `BaseNode402` master walks drives with). Each of our
//! drive's statuswords is the state it is in by `canopen`'s masks and no other; each transition
//! `canopen` commands with a controlword takes our drive where `canopen` expects; and from every
//! state our master's next controlword takes the step `canopen`'s master takes toward
//! operation enabled.

use canopen::cia402::{next_controlword, Drive, PowerState, QuickStopOption};

#[path = "../../log/tests/support/mod.rs"]
mod support;

const TABLES: &str = r#"
import json
from canopen.profiles.p402 import State402 as S
states = list(S.SW_MASK)
print(json.dumps({
    "masks": {k: list(v) for k, v in S.SW_MASK.items()},
    "transitions": [[a, b, cw] for (a, b), cw in S.TRANSITIONTABLE.items()],
    "next": {s: S.next_state_indirect(s) for s in states},
}))
"#;

/// A drive brought into `state` by controlwords and faults from power-on.
fn drive_in(state: PowerState, quick_stop_option: i16) -> Drive {
    use canopen::cia402::controlword::*;
    let mut d = Drive::new(QuickStopOption(quick_stop_option));
    if state == PowerState::NotReadyToSwitchOn {
        return d;
    }
    d.initialised();
    let path: &[u16] = match state {
        PowerState::ReadyToSwitchOn => &[SHUTDOWN],
        PowerState::SwitchedOn => &[SHUTDOWN, SWITCH_ON_CMD],
        PowerState::OperationEnabled => &[SHUTDOWN, SWITCH_ON_CMD, ENABLE_OPERATION_CMD],
        PowerState::QuickStopActive => &[
            SHUTDOWN,
            SWITCH_ON_CMD,
            ENABLE_OPERATION_CMD,
            QUICK_STOP_CMD,
        ],
        _ => &[],
    };
    for w in path {
        d.on_controlword(*w);
    }
    if matches!(state, PowerState::FaultReactionActive | PowerState::Fault) {
        d.fault();
        if state == PowerState::Fault {
            d.fault_reaction_done();
        }
    }
    assert_eq!(d.state(), state);
    d
}

fn by_name(name: &str) -> PowerState {
    PowerState::ALL
        .into_iter()
        .find(|s| s.name() == name)
        .unwrap_or_else(|| panic!("canopen names a state '{name}' this module lacks"))
}

#[test]
fn the_power_state_machine_is_the_one_pythons_canopen_drives() {
    if !support::python_with(&["canopen"]) {
        return;
    }
    let tables: serde_json::Value = serde_json::from_str(&support::python(TABLES, &[])).unwrap();

    // Statuswords: ours, in each state, match canopen's mask of that state and of no other.
    let masks = tables["masks"].as_object().unwrap();
    assert_eq!(masks.len(), PowerState::ALL.len());
    for state in PowerState::ALL {
        let word = drive_in(state, 2).statusword();
        let matching: Vec<&str> = masks
            .iter()
            .filter(|(_, m)| {
                let (mask, value) = (m[0].as_u64().unwrap(), m[1].as_u64().unwrap());
                u64::from(word) & mask == value
            })
            .map(|(name, _)| name.as_str())
            .collect();
        assert_eq!(
            matching,
            [state.name()],
            "statusword {word:#06x} in {state}"
        );
    }

    // Transitions canopen commands by controlword (the automatic ones aside: the drive makes
    // them itself).
    let transitions = tables["transitions"].as_array().unwrap();
    let mut commanded = 0;
    for t in transitions {
        let (from, to, word) = (
            t[0].as_str().unwrap(),
            t[1].as_str().unwrap(),
            t[2].as_u64().unwrap() as u16,
        );
        if matches!(
            from,
            "START" | "NOT READY TO SWITCH ON" | "FAULT REACTION ACTIVE"
        ) {
            continue;
        }
        let (from, to) = (by_name(from), by_name(to));
        // Transition 16 (quick stop active back to operation enabled) exists only for a quick
        // stop option of 5 to 8.
        let option = if from == PowerState::QuickStopActive && to == PowerState::OperationEnabled {
            6
        } else {
            2
        };
        let mut d = drive_in(from, option);
        assert_eq!(
            d.on_controlword(word),
            to,
            "{from} + controlword {word:#06x}, as canopen commands it"
        );
        commanded += 1;
    }
    // All but the three automatic ones.
    assert_eq!(commanded, transitions.len() - 3);
    assert!(commanded >= 13, "{commanded} transitions checked");

    // The master's path: from each state a master moves, our step goes where canopen's does.
    let next = tables["next"].as_object().unwrap();
    assert_eq!(next.len(), PowerState::ALL.len());
    for (from, to) in next {
        let from = by_name(from);
        if matches!(
            from,
            PowerState::NotReadyToSwitchOn | PowerState::FaultReactionActive
        ) {
            // The drive's own transitions: our master sends nothing and waits.
            assert_eq!(next_controlword(from, 0), None, "{from}");
            continue;
        }
        // Operation enabled is where canopen's path ends (it names none after it).
        let Some(to) = to.as_str().map(by_name) else {
            assert_eq!(from, PowerState::OperationEnabled);
            continue;
        };
        let mut d = drive_in(from, 2);
        let word = next_controlword(from, 0).unwrap();
        assert_eq!(d.on_controlword(word), to, "our master's step from {from}");
    }
}
