//! The workspace's structure as facts that a change cannot break unnoticed: no file-level import
//! circle in the crates' sources, no function over 100 lines outside tests, a short `main.rs`,
//! and a companion core (daemon, link, guidance, simulate) that names no SITL crate.
//!
//! The import graph is read from the text, not from the compiler: each `crate::a::b` and
//! `super::…::x` path of a file is resolved to the longest module prefix that is a file of the
//! same crate (its module tree follows its directories), comments and the trailing
//! `#[cfg(test)] mod tests` are left out, and a parent's own `mod child;` declarations are not
//! edges (a child naming its parent's items is the normal direction).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The longest a function may be, lines from its `fn` to its closing brace.
const MAX_FUNCTION_LINES: usize = 100;
/// The longest `src/main.rs` may be, lines: the binary's entry point dispatches, the commands
/// live in their own modules.
const MAX_MAIN_LINES: usize = 250;
/// Source roots of the workspace's crates, from the workspace root; `physics/src` is read when
/// it exists.
const CRATE_ROOTS: [&str; 3] = ["src", "sitl/src", "physics/src"];
/// The companion's own core, which flies vehicles over MAVLink and must not name the SITL.
const COMPANION_CORE: [&str; 4] = ["src/daemon", "src/link", "src/guidance", "src/simulate"];

/// Files → the files they import, by path.
type Graph = BTreeMap<String, BTreeSet<String>>;

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every `.rs` file under `dir`, as paths relative to `dir` with `/` separators, sorted.
fn rust_files(dir: &Path) -> Vec<String> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) {
        let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        for entry in entries {
            let path = entry.unwrap_or_else(|e| panic!("{}: {e}", dir.display())).path();
            if path.is_dir() {
                walk(root, &path, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let relative = path.strip_prefix(root).expect("under its root");
                out.push(relative.to_string_lossy().replace('\\', "/"));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// The crates' source roots that exist, each with its files (relative to the root) and texts.
fn crates() -> Vec<(String, Vec<(String, String)>)> {
    let root = workspace();
    CRATE_ROOTS
        .iter()
        .filter(|base| root.join(base).is_dir())
        .map(|base| {
            let files = rust_files(&root.join(base))
                .into_iter()
                .map(|file| {
                    let path = root.join(base).join(&file);
                    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                    (file, text)
                })
                .collect();
            ((*base).to_owned(), files)
        })
        .collect()
}

fn is_ident(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

/// The module path of a file of a crate: `link/codec.rs` → `[link, codec]`; `mod.rs`, `lib.rs`
/// and `main.rs` are their directory's module.
fn module_path(file: &str) -> Vec<String> {
    let stem = file.strip_suffix(".rs").unwrap_or(file);
    let mut parts: Vec<String> = stem.split('/').map(str::to_owned).collect();
    if parts.last().is_some_and(|last| ["mod", "lib", "main"].contains(&last.as_str())) {
        parts.pop();
    }
    parts
}

/// The text before the file's `#[cfg(test)] mod tests` (all of it when there is none).
fn strip_tests(text: &str) -> &str {
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let mut offset = 0;
    for (k, line) in lines.iter().enumerate() {
        if line.trim() == "#[cfg(test)]" {
            let next = lines[k + 1..].iter().find(|l| !l.trim().is_empty());
            if next.is_some_and(|l| l.trim_start().starts_with("mod tests")) {
                return &text[..offset];
            }
        }
        offset += line.len();
    }
    text
}

/// The text with every `//` comment (doc comments included) cut to the end of its line.
fn strip_comments(text: &str) -> String {
    text.lines().map(|line| line.find("//").map_or(line, |at| &line[..at])).collect::<Vec<_>>().join("\n")
}

/// The identifiers of a path `::a::b::c` starting at `at` in `bytes` (none when `at` is not
/// followed by `::` and an identifier).
fn path_after(bytes: &[u8], mut at: usize) -> Vec<String> {
    let mut parts = Vec::new();
    while bytes[at..].starts_with(b"::") {
        let start = at + 2;
        let end = start + bytes[start..].iter().take_while(|c| is_ident(**c)).count();
        if end == start {
            break;
        }
        parts.push(String::from_utf8_lossy(&bytes[start..end]).into_owned());
        at = end;
    }
    parts
}

/// Where each whole word `word` starts in `bytes`.
fn word_starts<'a>(bytes: &'a [u8], word: &'a [u8]) -> impl Iterator<Item = usize> + 'a {
    (0..bytes.len().saturating_sub(word.len() - 1))
        .filter(move |&at| bytes[at..].starts_with(word) && (at == 0 || !is_ident(bytes[at - 1])))
}

/// The paths a file of module `module` names through `crate::` and `super::`, as module paths
/// from the crate's root (`super` is the module's parent, whether the file is `x.rs` or
/// `x/mod.rs`).
fn named_paths(module: &[String], code: &str) -> Vec<Vec<String>> {
    let bytes = code.as_bytes();
    let mut paths: Vec<Vec<String>> = word_starts(bytes, b"crate").map(|at| path_after(bytes, at + 5)).collect();
    let mut at = 0;
    while at < bytes.len() {
        if !(bytes[at..].starts_with(b"super::") && (at == 0 || !is_ident(bytes[at - 1]))) {
            at += 1;
            continue;
        }
        let mut ups = 0;
        let mut end = at;
        while bytes[end..].starts_with(b"super::") {
            ups += 1;
            end += 7;
        }
        let rest = path_after(bytes, end - 2);
        let mut base: Vec<String> = module.to_vec();
        base.truncate(base.len().saturating_sub(ups));
        if !rest.is_empty() {
            base.extend(rest);
            paths.push(base);
        }
        at = end;
    }
    paths
}

/// The import graph of one crate, from its files (paths relative to its source root) and
/// texts; `prefix` is put before every path of the result. The binary's `main.rs` is no module.
fn crate_graph(prefix: &str, files: &[(String, String)]) -> Graph {
    let modules: BTreeMap<Vec<String>, &str> = files
        .iter()
        .filter(|(file, _)| file.rsplit('/').next() != Some("main.rs"))
        .map(|(file, _)| (module_path(file), file.as_str()))
        .collect();
    let resolve = |parts: &[String]| (0..=parts.len()).rev().find_map(|n| modules.get(&parts[..n]).copied());
    let mut graph = Graph::new();
    for (module, &file) in &modules {
        let text = &files.iter().find(|(f, _)| f == file).expect("a listed file").1;
        let code = strip_comments(strip_tests(text));
        let imports = named_paths(module, &code)
            .iter()
            .filter_map(|path| resolve(path))
            .filter(|target| *target != file)
            .map(|target| format!("{prefix}{target}"))
            .collect();
        graph.insert(format!("{prefix}{file}"), imports);
    }
    graph
}

/// The strongly connected groups of more than one file (Tarjan), each sorted, in the order found.
fn circles(graph: &Graph) -> Vec<Vec<String>> {
    struct Search<'g> {
        graph: &'g Graph,
        index: BTreeMap<&'g str, usize>,
        low: BTreeMap<&'g str, usize>,
        stack: Vec<&'g str>,
        on_stack: BTreeSet<&'g str>,
        found: Vec<Vec<String>>,
    }
    impl<'g> Search<'g> {
        fn visit(&mut self, v: &'g str) {
            let n = self.index.len();
            self.index.insert(v, n);
            self.low.insert(v, n);
            self.stack.push(v);
            self.on_stack.insert(v);
            for w in self.graph.get(v).into_iter().flatten() {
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
                let mut group = Vec::new();
                while let Some(w) = self.stack.pop() {
                    self.on_stack.remove(w);
                    group.push(w.to_owned());
                    if w == v {
                        break;
                    }
                }
                if group.len() > 1 {
                    group.sort();
                    self.found.push(group);
                }
            }
        }
    }
    let mut search = Search {
        graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: BTreeSet::new(),
        found: Vec::new(),
    };
    for v in graph.keys() {
        if !search.index.contains_key(v.as_str()) {
            search.visit(v);
        }
    }
    search.found
}

/// The name of the function a line declares (`pub(crate) async const unsafe fn name`), if it
/// declares one.
fn declared_function(line: &str) -> Option<&str> {
    let mut rest = line.trim_start();
    if let Some(after) = rest.strip_prefix("pub") {
        let after = match after.strip_prefix('(') {
            Some(inner) => &inner[inner.find(')')? + 1..],
            None => after,
        };
        if !after.starts_with(char::is_whitespace) {
            return None;
        }
        rest = after.trim_start();
    }
    for qualifier in ["async", "const", "unsafe"] {
        if let Some(after) = rest.strip_prefix(qualifier).filter(|a| a.starts_with(char::is_whitespace)) {
            rest = after.trim_start();
        }
    }
    let after = rest.strip_prefix("fn").filter(|a| a.starts_with(char::is_whitespace))?.trim_start();
    let name_len = after.bytes().take_while(|c| is_ident(*c)).count();
    (name_len > 0).then(|| &after[..name_len])
}

/// (line from 1, name, lines) of each function of `code` longer than `limit` lines, its body
/// found by counting braces from its `fn` line; a declaration that ends in `;` has none.
fn long_functions(code: &str, limit: usize) -> Vec<(usize, String, usize)> {
    let lines: Vec<&str> = code.lines().collect();
    let mut found = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let Some(name) = declared_function(lines[i]) else {
            i += 1;
            continue;
        };
        let (mut depth, mut opened, mut j) = (0i64, false, i);
        while j < lines.len() {
            depth += lines[j].matches('{').count() as i64 - lines[j].matches('}').count() as i64;
            opened |= lines[j].contains('{');
            if (opened && depth <= 0) || (!opened && lines[j].trim_end().ends_with(';')) {
                break;
            }
            j += 1;
        }
        let length = j - i + 1;
        if length > limit {
            found.push((i + 1, name.to_owned(), length));
        }
        i = if opened { j + 1 } else { i + 1 };
    }
    found
}

#[test]
fn no_file_level_import_circle() {
    let mut graph = Graph::new();
    for (base, files) in crates() {
        graph.extend(crate_graph(&format!("{base}/"), &files));
    }
    let found = circles(&graph);
    let listing: Vec<String> = found
        .iter()
        .map(|group| {
            let edges: Vec<String> = group
                .iter()
                .flat_map(|a| graph[a].iter().filter(|b| group.contains(b)).map(move |b| format!("    {a} -> {b}")))
                .collect();
            format!("  {}\n{}", group.join(" <-> "), edges.join("\n"))
        })
        .collect();
    assert!(found.is_empty(), "{} file-level import circles:\n{}", found.len(), listing.join("\n"));
}

#[test]
fn no_function_over_100_lines_outside_tests() {
    let mut offenders = Vec::new();
    for (base, files) in crates() {
        for (file, text) in files.iter().filter(|(file, _)| !file.contains("tests/")) {
            for (line, name, length) in long_functions(strip_tests(text), MAX_FUNCTION_LINES) {
                offenders.push(format!("  {base}/{file}:{line} {name}: {length} lines"));
            }
        }
    }
    assert!(offenders.is_empty(), "functions over {MAX_FUNCTION_LINES} lines:\n{}", offenders.join("\n"));
}

#[test]
fn main_rs_is_under_250_lines() {
    let path = workspace().join("src/main.rs");
    let lines = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).lines().count();
    assert!(lines < MAX_MAIN_LINES, "src/main.rs has {lines} lines, at most {} allowed", MAX_MAIN_LINES - 1);
}

#[test]
fn the_companion_core_names_no_sitl_crate() {
    let root = workspace();
    let mut offenders = Vec::new();
    for dir in COMPANION_CORE {
        for file in rust_files(&root.join(dir)) {
            let path = root.join(dir).join(&file);
            let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            for (k, line) in text.lines().enumerate().filter(|(_, l)| l.contains("formation_sitl")) {
                offenders.push(format!("  {dir}/{file}:{}: {}", k + 1, line.trim()));
            }
        }
    }
    assert!(offenders.is_empty(), "the companion's core names formation_sitl:\n{}", offenders.join("\n"));
}

/// A tiny crate in memory: `a` → `b/mod.rs` → `b/c` → `a` is a circle (through `crate::` and
/// `super::super::`), `d` importing `a` is not in it, and a test module's import and a
/// comment's path make no edge.
#[test]
fn the_graph_finds_a_circle_and_passes_a_tree() {
    let file = |path: &str, text: &str| (path.to_owned(), text.to_owned());
    let circle = [
        file("lib.rs", "pub mod a;\npub mod b;\npub mod d;\n"),
        file("a.rs", "use crate::b::Thing;\n"),
        file("b/mod.rs", "pub mod c;\npub struct Thing;\npub fn f() {\n    crate::b::c::g();\n}\n"),
        file("b/c.rs", "use super::super::a::X;\n"),
        file("d.rs", "use crate::a::X; // crate::d::Y\n#[cfg(test)]\nmod tests {\n    use crate::d::Z;\n}\n"),
    ];
    let graph = crate_graph("", &circle);
    assert_eq!(graph["b/c.rs"], BTreeSet::from(["a.rs".to_owned()]));
    assert_eq!(graph["d.rs"], BTreeSet::from(["a.rs".to_owned()]));
    assert_eq!(circles(&graph), [["a.rs", "b/c.rs", "b/mod.rs"].map(str::to_owned).to_vec()]);

    // The same files with c naming nothing back, and b/mod.rs naming a leaf beside it (a
    // `super` of a `mod.rs` is its parent): a tree.
    let mut tree = circle.to_vec();
    tree[3] = file("b/c.rs", "pub fn g() {}\n");
    tree[2].1.push_str("use super::e::E;\n");
    tree.push(file("e.rs", "pub struct E;\n"));
    let graph = crate_graph("", &tree);
    assert_eq!(graph["b/mod.rs"], BTreeSet::from(["b/c.rs".to_owned(), "e.rs".to_owned()]));
    assert!(circles(&graph).is_empty(), "{graph:?}");
}

/// Function lengths count from `fn` to the closing brace; a test module and a declaration
/// without a body count nothing.
#[test]
fn long_functions_are_counted_to_their_closing_brace() {
    let body = |n: usize| "    let x = 1;\n".repeat(n);
    let code = format!(
        "pub(crate) async fn long() {{\n{}}}\n\nfn short() {{\n{}}}\n\ntrait T {{\n    fn declared(&self);\n}}\n#[cfg(test)]\nmod tests {{\n    fn in_test() {{\n{}    }}\n}}\n",
        body(99),
        body(98),
        body(200)
    );
    assert_eq!(long_functions(strip_tests(&code), 100), [(1, "long".to_owned(), 101)]);
    assert_eq!(declared_function("    pub(super) const unsafe fn f<T>() {"), Some("f"));
    assert_eq!(declared_function("    let fn_name = 1;"), None);
}
