//! The crate's top-level modules must form a directed acyclic graph.
//!
//! Every `src/**/*.rs` file belongs to a top-level module (`src/foo.rs` and `src/foo/**` to
//! `foo`; `src/lib.rs` and `src/bin/**` are left out). A reference from module `foo` to module
//! `bar` is a path that names `bar` at the crate root: `crate::bar::…` anywhere in the code
//! (`use` statements, expressions, types, `$crate` in macros), an item of a grouped
//! `use crate::{bar, baz::X}`, or a chain of `super::` that climbs to the root (`super::bar` in
//! `src/foo/x.rs`). Comments, doc comments and string and character literals are skipped, so an
//! intra-doc link or a message naming a module is no dependency. Test modules inside `src/`
//! count like any other code. Items re-exported at the root by `src/lib.rs` (`crate::Error`)
//! name no module and are not followed.
//!
//! Run with `cargo test --test suite module_graph:: -- --nocapture` to see the edges.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};

/// A place in the source: the file (relative to the crate root) and the line.
type Place = (String, usize);

/// A directed graph of module names; each edge keeps the places that make it.
type Graph = BTreeMap<String, BTreeMap<String, BTreeSet<Place>>>;

/// `src/a.rs:3, src/b.rs:10`.
fn places(at: &BTreeSet<Place>) -> String {
    at.iter().map(|(file, line)| format!("{file}:{line}")).collect::<Vec<_>>().join(", ")
}

/// Replace comments and the contents of string and character literals by spaces (newlines are
/// kept, so lines still count), leaving only code.
fn strip_comments_and_literals(src: &str) -> String {
    let c: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let blank = |ch: char| if ch == '\n' { '\n' } else { ' ' };
    let is_ident = |ch: char| ch.is_alphanumeric() || ch == '_';
    let mut i = 0;
    while i < c.len() {
        let prev_ident = i > 0 && is_ident(c[i - 1]);
        if c[i] == '/' && c.get(i + 1) == Some(&'/') {
            while i < c.len() && c[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c[i] == '/' && c.get(i + 1) == Some(&'*') {
            // Block comments nest.
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(blank(c[i]));
                    i += 1;
                }
            }
        } else if !prev_ident && raw_string_start(&c, i).is_some() {
            // r"…", r#"…"#, br#"…"#, cr"…": no escapes, ends at the quote and as many hashes.
            let (open, hashes) = raw_string_start(&c, i).unwrap_or((0, 0));
            for _ in i..open + 1 {
                out.push(' ');
            }
            i = open + 1;
            while i < c.len() {
                if c[i] == '"' && (1..=hashes).all(|h| c.get(i + h) == Some(&'#')) {
                    for _ in 0..hashes + 1 {
                        out.push(' ');
                    }
                    i += hashes + 1;
                    break;
                }
                out.push(blank(c[i]));
                i += 1;
            }
        } else if c[i] == '"' {
            out.push(' ');
            i += 1;
            while i < c.len() && c[i] != '"' {
                if c[i] == '\\' && i + 1 < c.len() {
                    out.push(' ');
                    i += 1;
                }
                out.push(blank(c[i]));
                i += 1;
            }
            out.push(' ');
            i += 1;
        } else if c[i] == '\'' {
            // A character literal ('x', '\n', '\u{..}', '\''), or else a lifetime or label.
            let end = if c.get(i + 1) == Some(&'\\') {
                (i + 3..c.len().min(i + 12)).find(|&j| c[j] == '\'')
            } else if c.get(i + 2) == Some(&'\'') {
                Some(i + 2)
            } else {
                None
            };
            match end {
                Some(end) => {
                    for _ in i..=end {
                        out.push(' ');
                    }
                    i = end + 1;
                }
                None => {
                    out.push('\'');
                    i += 1;
                }
            }
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// If a raw string starts at `i` (`r"`, `r#"`, `br"`, `cr#"`, …): the index of its opening
/// quote and its number of hashes.
fn raw_string_start(c: &[char], i: usize) -> Option<(usize, usize)> {
    let mut j = i;
    if matches!(c.get(j), Some('b' | 'c')) {
        j += 1;
    }
    if c.get(j) != Some(&'r') {
        return None;
    }
    j += 1;
    let mut hashes = 0;
    while c.get(j) == Some(&'#') {
        hashes += 1;
        j += 1;
    }
    (c.get(j) == Some(&'"')).then_some((j, hashes))
}

/// A token of stripped code: an identifier or keyword, `::`, or one punctuation character; with
/// its line.
fn tokens(code: &str) -> Vec<(String, usize)> {
    let c: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let (mut i, mut line) = (0, 1);
    while i < c.len() {
        let ch = c[i];
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if ch.is_alphanumeric() || ch == '_' {
            let start = i;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            out.push((c[start..i].iter().collect(), line));
        } else if ch == ':' && c.get(i + 1) == Some(&':') {
            out.push(("::".into(), line));
            i += 2;
        } else {
            out.push((ch.to_string(), line));
            i += 1;
        }
    }
    out
}

fn is_ident(t: &str) -> bool {
    t.chars().next().is_some_and(|ch| ch.is_alphabetic() || ch == '_')
}

/// The root-level names a file's code refers to, with their lines: `crate::name`, the items of
/// `crate::{…}`, and `super::…::name` that climbs to the root. `depth` is the file's module
/// depth below the root (1 for `src/foo.rs` and `src/foo/mod.rs`, 2 for `src/foo/bar.rs`).
fn root_references(src: &str, depth: usize) -> Vec<(String, usize)> {
    let toks = tokens(&strip_comments_and_literals(src));
    let t = |i: usize| toks.get(i).map_or("", |(s, _)| s.as_str());
    let mut out = Vec::new();
    // Inline `mod name { … }` blocks deepen `super`: the brace depth at which each one opened.
    let mut inline_mods: Vec<usize> = Vec::new();
    let mut braces = 0usize;
    let mut i = 0;
    while i < toks.len() {
        match t(i) {
            "{" => braces += 1,
            "}" => {
                braces = braces.saturating_sub(1);
                if inline_mods.last() == Some(&braces) {
                    inline_mods.pop();
                }
            }
            "mod" if is_ident(t(i + 1)) && t(i + 2) == "{" => inline_mods.push(braces),
            _ => {}
        }
        let starts_path = i == 0 || t(i - 1) != "::";
        // The index of the first segment after a prefix that denotes the crate root.
        let root_at = if starts_path && t(i) == "crate" && t(i + 1) == "::" {
            Some(i + 2)
        } else if starts_path && t(i) == "super" {
            let mut j = i;
            let mut supers = 0;
            while t(j) == "super" && t(j + 1) == "::" {
                supers += 1;
                j += 2;
            }
            (supers > 0 && supers == depth + inline_mods.len()).then_some(j)
        } else {
            None
        };
        let Some(at) = root_at else {
            i += 1;
            continue;
        };
        if is_ident(t(at)) {
            out.push((t(at).to_string(), toks[at].1));
            i = at;
        } else if t(at) == "{" {
            // A group: the first segment of each item at the group's own level.
            let mut level = 0;
            let mut item_start = true;
            let mut j = at;
            while j < toks.len() {
                match t(j) {
                    "{" => {
                        level += 1;
                        item_start = level == 1;
                    }
                    "}" => {
                        level -= 1;
                        if level == 0 {
                            break;
                        }
                    }
                    "," if level == 1 => item_start = true,
                    s if item_start && level == 1 => {
                        if is_ident(s) && s != "self" {
                            out.push((s.to_string(), toks[j].1));
                        }
                        item_start = false;
                    }
                    _ => {}
                }
                j += 1;
            }
            // Leave the group's braces to the main loop, which counts them.
            i = at;
        } else {
            i = at;
        }
    }
    out
}

/// The top-level module of a file under `src/` (relative path), and its module depth; `None`
/// for `lib.rs`, `main.rs` and `bin/**`.
fn module_of(rel: &Path) -> Option<(String, usize)> {
    let parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    let first = parts.first()?;
    if parts.len() == 1 && (first == "lib.rs" || first == "main.rs") || first == "bin" {
        return None;
    }
    let top = first.strip_suffix(".rs").unwrap_or(first).to_string();
    let last = parts.last().map_or("", String::as_str);
    let depth = if last == "mod.rs" { parts.len() - 1 } else { parts.len() };
    Some((top, depth))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("read {}: {e}", dir.display()))
        .map(|e| e.expect("directory entry").path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The graph of the crate's top-level modules: every module, and an edge for each reference
/// from one module to another.
fn crate_graph() -> Graph {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let owned: Vec<(PathBuf, String, usize)> = files
        .into_iter()
        .filter_map(|f| {
            let rel = f.strip_prefix(&src).expect("under src").to_path_buf();
            module_of(&rel).map(|(m, d)| (rel, m, d))
        })
        .collect();
    let modules: BTreeSet<String> = owned.iter().map(|(_, m, _)| m.clone()).collect();
    let mut graph: Graph = modules.iter().map(|m| (m.clone(), BTreeMap::new())).collect();
    for (rel, module, depth) in &owned {
        let path = src.join(rel);
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
        for (name, line) in root_references(&text, *depth) {
            if &name != module && modules.contains(&name) {
                let at = (format!("src/{}", rel.display()), line);
                graph.entry(module.clone()).or_default().entry(name).or_default().insert(at);
            }
        }
    }
    graph
}

/// The strongly connected components of more than one node (Tarjan), each sorted, in order of
/// their smallest node. The graph has no cycle exactly when this is empty (self-edges aside).
fn cyclic_components(graph: &Graph) -> Vec<Vec<String>> {
    struct Tarjan<'g> {
        graph: &'g Graph,
        index: BTreeMap<&'g str, usize>,
        low: BTreeMap<&'g str, usize>,
        stack: Vec<&'g str>,
        on_stack: BTreeSet<&'g str>,
        out: Vec<Vec<String>>,
    }
    impl<'g> Tarjan<'g> {
        fn visit(&mut self, v: &'g str) {
            let n = self.index.len();
            self.index.insert(v, n);
            self.low.insert(v, n);
            self.stack.push(v);
            self.on_stack.insert(v);
            let graph = self.graph;
            for w in graph.get(v).into_iter().flat_map(|e| e.keys()) {
                let w = w.as_str();
                if !self.index.contains_key(w) {
                    self.visit(w);
                    let low = self.low[v].min(self.low[w]);
                    self.low.insert(v, low);
                } else if self.on_stack.contains(w) {
                    let low = self.low[v].min(self.index[w]);
                    self.low.insert(v, low);
                }
            }
            if self.low[v] == self.index[v] {
                let mut component = Vec::new();
                while let Some(w) = self.stack.pop() {
                    self.on_stack.remove(w);
                    component.push(w.to_string());
                    if w == v {
                        break;
                    }
                }
                if component.len() > 1 {
                    component.sort();
                    self.out.push(component);
                }
            }
        }
    }
    let mut t = Tarjan {
        graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: BTreeSet::new(),
        out: Vec::new(),
    };
    let nodes: BTreeSet<&str> =
        graph.iter().flat_map(|(v, e)| std::iter::once(v.as_str()).chain(e.keys().map(String::as_str))).collect();
    for v in nodes {
        if !t.index.contains_key(v) {
            t.visit(v);
        }
    }
    t.out.sort();
    t.out
}

/// A shortest cycle through `start` inside `component` (breadth-first), as its nodes with
/// `start` first and last.
fn cycle_through(graph: &Graph, component: &[String], start: &str) -> Vec<String> {
    let inside: BTreeSet<&str> = component.iter().map(String::as_str).collect();
    let mut parent: BTreeMap<&str, &str> = BTreeMap::new();
    let mut queue = VecDeque::from([start]);
    while let Some(v) = queue.pop_front() {
        for w in graph.get(v).into_iter().flat_map(|e| e.keys()).map(String::as_str) {
            if !inside.contains(w) {
                continue;
            }
            if w == start {
                let mut path = vec![start.to_string()];
                let mut at = v;
                while at != start {
                    path.push(at.to_string());
                    at = parent[at];
                }
                path.push(start.to_string());
                path.reverse();
                return path;
            }
            if !parent.contains_key(w) {
                parent.insert(w, v);
                queue.push_back(w);
            }
        }
    }
    Vec::new()
}

/// One paragraph per cyclic component: its modules, a shortest cycle, and every edge inside it
/// with the places that make it (the edges to cut).
fn describe_cycles(graph: &Graph, components: &[Vec<String>]) -> String {
    let mut s = String::new();
    for comp in components {
        let cycle = cycle_through(graph, comp, &comp[0]);
        s.push_str(&format!("cycle among {{{}}}: {}\n", comp.join(", "), cycle.join(" -> ")));
        for from in comp {
            for (to, at) in graph.get(from).into_iter().flatten() {
                if comp.contains(to) {
                    s.push_str(&format!("    {from} -> {to}  ({})\n", places(at)));
                }
            }
        }
    }
    s
}

#[test]
fn top_level_modules_form_no_cycle() {
    let graph = crate_graph();
    assert!(graph.len() > 3, "too few modules found: {:?}", graph.keys().collect::<Vec<_>>());
    println!("module graph ({} modules):", graph.len());
    for (from, edges) in &graph {
        for (to, at) in edges {
            println!("{from} -> {to}    via {}", places(at));
        }
    }
    let components = cyclic_components(&graph);
    let report = describe_cycles(&graph, &components);
    if !report.is_empty() {
        println!("\n{report}");
    }
    assert!(components.is_empty(), "the top-level modules have {} cycle(s):\n{report}", components.len());
}

fn synthetic(edges: &[(&str, &str)]) -> Graph {
    let mut g = Graph::new();
    for (a, b) in edges {
        g.entry(a.to_string()).or_default().entry(b.to_string()).or_default().insert(("test.rs".into(), 1));
        g.entry(b.to_string()).or_default();
    }
    g
}

#[test]
fn cycle_detector_finds_planted_cycles_and_passes_a_dag() {
    let dag = synthetic(&[("a", "b"), ("b", "c"), ("a", "c"), ("c", "d"), ("e", "a")]);
    assert!(cyclic_components(&dag).is_empty());
    let g = synthetic(&[("a", "b"), ("b", "c"), ("c", "a"), ("c", "d"), ("d", "e"), ("e", "d"), ("f", "a")]);
    let comps = cyclic_components(&g);
    assert_eq!(comps, [vec!["a", "b", "c"], vec!["d", "e"]]);
    assert_eq!(cycle_through(&g, &comps[0], "a"), ["a", "b", "c", "a"]);
    assert_eq!(cycle_through(&g, &comps[1], "d"), ["d", "e", "d"]);
    let report = describe_cycles(&g, &comps);
    assert!(report.contains("cycle among {a, b, c}: a -> b -> c -> a"), "{report}");
    assert!(report.contains("    c -> a  (test.rs:1)") && !report.contains("c -> d"), "{report}");
}

#[test]
fn references_come_from_paths_and_use_groups_not_comments_or_literals() {
    let src = r####"
//! Doc: crate::doc_comment and [`crate::doc_link`].
use crate::{alpha, beta::Thing, gamma::{x, y}, self as root};
use crate::delta::Other;
use super::epsilon; // at depth 1, super is the root
/* block crate::block /* nested crate::nested */ crate::still_block */
fn f<'a>(x: &'a str) -> char {
    let _ = "crate::in_string \" crate::escaped";
    let _ = r#"crate::raw "quoted" crate::raw2"#;
    let _ = crate::zeta::call();
    let _ = '"'; let _ = '\''; let _ = crate::eta::X;
    '{'
}
mod tests {
    use super::super::theta;
    use super::not_root;
}
use super::super::too_far;
macro_rules! m { () => { $crate::iota::f() } }
"####;
    let names: Vec<String> = root_references(src, 1).into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ["alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta", "theta", "iota"]);
    // Two levels down, one `super` stays inside the module and two reach the root.
    let nested = "use super::sibling;\nuse super::super::{kappa, lambda::Z};\n";
    let found: Vec<(String, usize)> = root_references(nested, 2);
    assert_eq!(found, [("kappa".to_string(), 2), ("lambda".to_string(), 2)]);
    assert_eq!(module_of(Path::new("algos/sac/mod.rs")), Some(("algos".into(), 2)));
    assert_eq!(module_of(Path::new("report.rs")), Some(("report".into(), 1)));
    assert_eq!(module_of(Path::new("report/mod.rs")), Some(("report".into(), 1)));
    assert_eq!(module_of(Path::new("lib.rs")), None);
    assert_eq!(module_of(Path::new("bin/tailsafe.rs")), None);
}
