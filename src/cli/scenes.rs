//! `drape scenes`: the scenes built into this binary.

use serde::Serialize;

use super::{ScenesArgs, print_json};
use crate::scene::builtin;

/// One entry of `drape scenes --json`.
#[derive(Debug, Serialize)]
struct SceneEntry<'a> {
    name: &'a str,
    description: &'a str,
}

pub(super) fn cmd_scenes(a: ScenesArgs) -> anyhow::Result<()> {
    let list = builtin::list();
    if a.json {
        let entries: Vec<SceneEntry> = list
            .iter()
            .map(|b| SceneEntry {
                name: b.name,
                description: &b.description,
            })
            .collect();
        return print_json(&entries);
    }
    let width = list.iter().map(|b| b.name.len()).max().unwrap_or(0);
    for b in list {
        println!("{:<width$}  {}", b.name, b.description);
    }
    Ok(())
}
