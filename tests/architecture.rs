//! The library's module graph: dependencies flow one way through the layers, and no two
//! modules import each other, directly or through others. Read from the `crate::` paths
//! of every library file (the commands in `src/cli/` belong to the binary, so the compiler
//! already stops the library from using them).
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The layers in order: a module may use its own layer and those before it.
const LAYERS: [&str; 9] = ["error", "config", "input", "output", "incremental", "stages", "elements", "engine", "tools"];

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Module path of a library file (`src/config/campaign.rs` → `config::campaign`, a
/// `mod.rs` names its folder); None for the crate root and the binary.
fn module_of(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).filter(|p| p != "mod").collect();
    match parts.first().map(String::as_str) {
        None | Some("lib") | Some("main") | Some("cli") => None,
        _ => Some(parts.join("::")),
    }
}

/// Every `crate::a::b…` path in the text, also inside `use crate::{a::b, …}` groups, cut
/// to the longest prefix that is a known module.
fn uses(text: &str, modules: &BTreeSet<String>) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    let mut paths: Vec<String> = Vec::new();
    for (i, _) in text.match_indices("crate::") {
        let rest = &text[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            paths.extend(group[..end].split(',').map(|s| s.trim().to_string()));
        } else {
            let end = rest.find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':')).unwrap_or(rest.len());
            paths.push(rest[..end].to_string());
        }
    }
    for p in paths {
        let segments: Vec<&str> = p.split("::").filter(|s| !s.is_empty()).collect();
        for n in (1..=segments.len()).rev() {
            let candidate = segments[..n].join("::");
            if modules.contains(&candidate) {
                found.insert(candidate);
                break;
            }
        }
    }
    found
}

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    let texts: Vec<(String, String)> =
        files.iter().filter_map(|f| Some((module_of(&src, f)?, std::fs::read_to_string(f).unwrap()))).collect();
    let modules: BTreeSet<String> = texts.iter().map(|(m, _)| m.clone()).collect();
    texts
        .iter()
        .map(|(m, t)| {
            let mut deps = uses(t, &modules);
            deps.remove(m);
            (m.clone(), deps)
        })
        .collect()
}

fn layer(module: &str) -> usize {
    let top = module.split("::").next().unwrap();
    LAYERS.iter().position(|l| *l == top).unwrap_or_else(|| panic!("module {module} is in no layer of {LAYERS:?}"))
}

#[test]
fn dependencies_flow_one_way_through_the_layers() {
    let g = graph();
    assert!(g.len() > 30, "found only {} modules", g.len());
    let upward: Vec<String> =
        g.iter().flat_map(|(m, deps)| deps.iter().filter(|d| layer(d) > layer(m)).map(move |d| format!("{m} → {d}"))).collect();
    assert!(upward.is_empty(), "modules using a later layer: {upward:?}");
}

#[test]
fn no_import_cycles_between_modules() {
    let g = graph();
    // Depth-first search; a grey node met again closes a cycle.
    fn visit<'a>(
        m: &'a str,
        g: &'a BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<&'a str, u8>,
        stack: &mut Vec<&'a str>,
    ) -> Option<Vec<String>> {
        state.insert(m, 1);
        stack.push(m);
        for d in &g[m] {
            match state.get(d.as_str()) {
                Some(1) => {
                    let from = stack.iter().position(|s| s == d).unwrap();
                    let mut cycle: Vec<String> = stack[from..].iter().map(|s| s.to_string()).collect();
                    cycle.push(d.clone());
                    return Some(cycle);
                }
                Some(_) => {}
                None => {
                    if let Some(c) = visit(d, g, state, stack) {
                        return Some(c);
                    }
                }
            }
        }
        stack.pop();
        state.insert(m, 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in g.keys() {
        if !state.contains_key(m.as_str()) {
            if let Some(cycle) = visit(m, &g, &mut state, &mut Vec::new()) {
                panic!("import cycle: {}", cycle.join(" → "));
            }
        }
    }
}

#[test]
fn the_checker_sees_groups_and_nested_paths() {
    let modules: BTreeSet<String> = ["config", "config::campaign", "output::sink", "output"].iter().map(|s| s.to_string()).collect();
    let text =
        "use crate::config::campaign::{Campaign, RoomInfo};\nuse crate::{output::sink, error};\nlet x = crate::output::sink::write(1);";
    let found = uses(text, &modules);
    assert_eq!(found, ["config::campaign", "output::sink"].iter().map(|s| s.to_string()).collect());
}
