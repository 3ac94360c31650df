//! The library's layers run one way: model → estimate/predict → control → config → ipc →
//! record (file schemas) → plan/metrics → sim → pipeline/report/monitor/replay → experiment →
//! cli. This reads every `crate::…` (and `super::…`) path in `src/` and checks that a module
//! imports only from lower layers, and that no two file modules import each other, however
//! indirectly. It is a text scan, not a compiler: it sees every path written in the code
//! (tests inside a file included), which is what a reader sees too.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every top-level module with its layer; a module may import only from lower layers.
const LAYERS: &[(&str, u8)] = &[
    ("clock", 0),
    ("exit", 0),
    ("floats", 0),
    ("linalg", 0),
    ("process", 0),
    ("rng", 0),
    ("signals", 0),
    ("model", 1),
    ("estimate", 2),
    ("predict", 2),
    ("control", 3),
    ("config", 4),
    ("ipc", 5),
    ("record", 6),
    ("metrics", 7),
    ("plan", 7),
    ("sim", 8),
    ("monitor", 9),
    ("pipeline", 9),
    ("replay", 9),
    ("report", 9),
    ("experiment", 10),
    ("cli", 11),
];

type Module = Vec<String>;

fn modules(dir: &Path, prefix: &[String], out: &mut BTreeMap<Module, String>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path: PathBuf = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().into_owned();
        if path.is_dir() {
            modules(&path, &[prefix, &[name]].concat(), out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let module = if name == "mod" || name == "lib" { prefix.to_vec() } else { [prefix, &[name]].concat() };
            out.insert(module, std::fs::read_to_string(&path).unwrap());
        }
    }
}

/// The paths `crate::a::b…` a source names (comments left out), as segment lists; `super::`
/// is resolved against `module`. Braced groups (`crate::{a, b::c}`) give one path each.
fn paths(module: &Module, text: &str) -> Vec<Module> {
    let code: String = text.lines().map(|l| l.split("//").next().unwrap_or("")).collect::<Vec<_>>().join("\n");
    let mut found = Vec::new();
    for (root, base) in [("crate::", Vec::new()), ("super::", module[..module.len().saturating_sub(1)].to_vec())] {
        let mut rest = code.as_str();
        while let Some(at) = rest.find(root) {
            let before = rest[..at].chars().next_back();
            rest = &rest[at + root.len()..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            if let Some(group) = rest.strip_prefix('{') {
                let inner = &group[..group.find('}').unwrap_or(group.len())];
                for item in inner.split(',') {
                    let segs: Vec<String> = item.trim().split("::").map(|s| s.trim().to_owned()).collect();
                    if segs.first().is_some_and(|s| !s.is_empty()) {
                        found.push([base.clone(), segs].concat());
                    }
                }
                continue;
            }
            let end = rest.find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':')).unwrap_or(rest.len());
            let segs: Vec<String> = rest[..end].split("::").filter(|s| !s.is_empty()).map(str::to_owned).collect();
            found.push([base.clone(), segs].concat());
        }
    }
    found
}

#[test]
fn modules_import_only_from_lower_layers_and_never_in_a_cycle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut sources = BTreeMap::new();
    modules(&src, &[], &mut sources);
    let layer: BTreeMap<&str, u8> = LAYERS.iter().copied().collect();
    for top in sources.keys().filter_map(|m| m.first()) {
        assert!(layer.contains_key(top.as_str()), "src/{top}: give it a layer in tests/layers.rs");
    }
    let known: BTreeSet<&Module> = sources.keys().collect();
    let mut edges: BTreeMap<Module, BTreeSet<Module>> = BTreeMap::new();
    let mut wrong = Vec::new();
    for (module, text) in &sources {
        for path in paths(module, text) {
            // The file module it names: its longest prefix that is one.
            let Some(target) = (1..=path.len()).rev().map(|n| path[..n].to_vec()).find(|p| known.contains(p)) else {
                continue;
            };
            if module.starts_with(&target) || target.starts_with(module) {
                continue; // itself, a parent (re-exports) or a child
            }
            let (from, to) = (&module[0], &target[0]);
            if from != to && layer[from.as_str()] <= layer[to.as_str()] {
                wrong.push(format!("{} → {}", module.join("::"), target.join("::")));
            }
            edges.entry(module.clone()).or_default().insert(target);
        }
    }
    wrong.sort();
    wrong.dedup();
    assert!(wrong.is_empty(), "imports that do not run down the layers:\n  {}", wrong.join("\n  "));

    // No cycle: a depth-first search that meets a module on its own path.
    fn visit(
        m: &Module,
        edges: &BTreeMap<Module, BTreeSet<Module>>,
        path: &mut Vec<Module>,
        done: &mut BTreeSet<Module>,
    ) -> Option<Vec<Module>> {
        if let Some(at) = path.iter().position(|p| p == m) {
            return Some(path[at..].to_vec());
        }
        if done.contains(m) {
            return None;
        }
        path.push(m.clone());
        for next in edges.get(m).into_iter().flatten() {
            if let Some(cycle) = visit(next, edges, path, done) {
                return Some(cycle);
            }
        }
        path.pop();
        done.insert(m.clone());
        None
    }
    let mut done = BTreeSet::new();
    for module in sources.keys() {
        if let Some(cycle) = visit(module, &edges, &mut Vec::new(), &mut done) {
            let names: Vec<String> = cycle.iter().map(|m| m.join("::")).collect();
            panic!("an import cycle: {}", names.join(" → "));
        }
    }
}

#[test]
fn the_scan_sees_imports_of_every_form() {
    let module: Module = vec!["pipeline".into(), "plant".into()];
    let text = "use crate::{model::Diverged, ipc};\nuse super::Role; // crate::not_this\nlet x = crate::plan::Clock::LOCKSTEP;";
    let found = paths(&module, text);
    let shown: Vec<String> = found.iter().map(|p| p.join("::")).collect();
    assert_eq!(shown, ["model::Diverged", "ipc", "plan::Clock::LOCKSTEP", "pipeline::Role"]);
}
