//! The tables in README.md and docs/experiment.md are what `guard sim` prints (issue 13, item 7):
//! numbers that cannot drift.
//!
//! Every block between
//!
//! ```text
//! <!-- generated: guard sim ARGS -->
//! ...
//! <!-- end generated -->
//! ```
//!
//! is regenerated here by running the `guard` binary with `sim ARGS` from the repository root,
//! and must equal the committed text exactly (a Markdown table as printed by `--markdown`;
//! anything else inside a ```` ```text ```` fence). Only `guard sim` runs (seconds each) are
//! checked; the sweeps take minutes and carry a `<!-- generated (sweep, not checked in CI) -->`
//! note instead. To regenerate every checked block after a change that moves the numbers:
//!
//! ```sh
//! DELAYGUARD_BLESS=1 cargo test -p guard --test doc_tables
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;

const OPEN: &str = "<!-- generated: ";
const CLOSE: &str = "<!-- end generated -->";
const BLESS: &str = "DELAYGUARD_BLESS=1 cargo test -p guard --test doc_tables";

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// One generated block: the command after `guard`, and the byte range of its content.
struct Block {
    args: Vec<String>,
    start: usize,
    end: usize,
}

fn blocks(text: &str, file: &str) -> Vec<Block> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(i) = text[from..].find(OPEN) {
        let open = from + i;
        let line_end = open + text[open..].find("-->\n").expect("marker closes") + 4;
        let cmd = text[open + OPEN.len()..line_end - 4].trim();
        let args: Vec<String> = cmd.split_whitespace().map(str::to_string).collect();
        assert!(
            args.len() > 2 && args[0] == "guard" && args[1] == "sim",
            "{file}: a checked block must be a `guard sim` command, got {cmd:?}"
        );
        assert!(
            args.iter().any(|a| a == "--no-files"),
            "{file}: {cmd:?} needs --no-files (the check must not write into the repository)"
        );
        let end = line_end
            + text[line_end..]
                .find(CLOSE)
                .unwrap_or_else(|| panic!("{file}: {cmd:?} has no {CLOSE}"));
        out.push(Block {
            args: args[1..].to_vec(),
            start: line_end,
            end,
        });
        from = end + CLOSE.len();
    }
    out
}

/// What the block must contain: the command's output, fenced unless it is a Markdown table.
fn render(args: &[String]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_guard"))
        .args(args)
        .current_dir(repo_root())
        .output()
        .expect("guard runs");
    assert!(
        out.status.success(),
        "guard {} failed:\n{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    if text.starts_with('|') {
        text
    } else {
        format!("```text\n{text}```\n")
    }
}

#[test]
fn committed_tables_equal_what_guard_sim_prints() {
    let bless = std::env::var_os("DELAYGUARD_BLESS").is_some_and(|v| v == "1");
    let mut checked = 0;
    let mut stale = Vec::new();
    for file in ["README.md", "docs/experiment.md"] {
        let path = repo_root().join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        let mut fixed = String::new();
        let mut copied = 0;
        for b in blocks(&text, file) {
            let want = render(&b.args);
            checked += 1;
            let got = &text[b.start..b.end];
            if got != want {
                stale.push(format!(
                    "{file}: `guard {}`\n--- committed\n{got}--- printed now\n{want}",
                    b.args.join(" ")
                ));
            }
            fixed.push_str(&text[copied..b.start]);
            fixed.push_str(&want);
            copied = b.end;
        }
        fixed.push_str(&text[copied..]);
        if bless && fixed != text {
            std::fs::write(&path, fixed).unwrap();
        }
    }
    assert!(checked >= 4, "only {checked} generated blocks found");
    assert!(
        bless || stale.is_empty(),
        "{} table(s) differ from what guard sim prints now; regenerate them with\n  {BLESS}\n\n{}",
        stale.len(),
        stale.join("\n")
    );
}
