//! The command line's finish: every subcommand's `--help` has examples, `cmufc completions`
//! writes a script that knows every subcommand, and `--version` names the git revision.

use crate::cmufc;
use std::process::{Command, Output};

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The subcommands `cmufc --help` lists (its "Commands:" section), without `help`.
fn subcommands() -> Vec<String> {
    let o = cmufc(&["--help"]);
    assert!(o.status.success());
    let text = stdout(&o);
    let section = text
        .split("Commands:\n")
        .nth(1)
        .unwrap_or_else(|| panic!("no Commands: section in\n{text}"));
    let subs: Vec<String> = section
        .lines()
        .take_while(|l| l.starts_with("  "))
        // A subcommand's row, not a wrapped continuation line.
        .filter(|l| !l.starts_with("   "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|w| *w != "help")
        .map(str::to_string)
        .collect();
    for want in [
        "sim",
        "run",
        "sitl",
        "launch",
        "replay",
        "check",
        "completions",
    ] {
        assert!(subs.iter().any(|s| s == want), "{want} not in {subs:?}");
    }
    subs
}

#[test]
fn every_subcommand_help_has_examples() {
    for sub in subcommands() {
        let o = cmufc(&[&sub, "--help"]);
        let text = stdout(&o);
        assert!(o.status.success(), "cmufc {sub} --help failed:\n{text}");
        let examples = text
            .split("Examples:\n")
            .nth(1)
            .unwrap_or_else(|| panic!("cmufc {sub} --help has no Examples:\n{text}"));
        // At least one example, and it runs this very subcommand.
        let first = examples.lines().next().unwrap_or("").trim();
        assert!(
            examples.contains(&format!("cmufc {sub}")),
            "cmufc {sub} --help: examples do not run `cmufc {sub}`: {first:?}\n{text}"
        );
    }
}

#[test]
fn completions_bash_mention_every_subcommand() {
    let subs = subcommands();
    let o = cmufc(&["completions", "bash"]);
    let script = stdout(&o);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        script.contains("complete -F"),
        "not a bash completion script"
    );
    for sub in &subs {
        assert!(
            script.contains(sub.as_str()),
            "completion script lacks {sub}"
        );
    }
    // Options of a subcommand are completed too.
    assert!(script.contains("--allow-missing-peers"));
    for shell in ["zsh", "fish", "elvish", "powershell"] {
        let o = cmufc(&["completions", shell]);
        assert!(o.status.success() && !o.stdout.is_empty(), "{shell}");
    }
    // An unknown shell is a usage error naming the valid ones.
    let o = cmufc(&["completions", "tcsh"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("bash"));
}

#[test]
fn version_names_the_crate_version_and_the_git_revision() {
    let o = cmufc(&["--version"]);
    assert!(o.status.success());
    let line = stdout(&o);
    let line = line.trim();
    let want = format!("cmufc {} (git ", env!("CARGO_PKG_VERSION"));
    let rev = line
        .strip_prefix(&want)
        .and_then(|r| r.strip_suffix(')'))
        .unwrap_or_else(|| panic!("{line:?} is not `{want}REV)`"));
    let hex = rev.strip_suffix("-dirty").unwrap_or(rev);
    assert!(
        rev == "unknown" || (hex.len() >= 7 && hex.chars().all(|c| c.is_ascii_hexdigit())),
        "revision {rev:?} is neither a short hash nor \"unknown\""
    );
    // Built inside this git checkout, it is a real revision of the repository.
    let git = Command::new("git")
        .args(["cat-file", "-t", hex])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output();
    if let Ok(g) = git
        && std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.git")).exists()
        && rev != "unknown"
    {
        assert_eq!(String::from_utf8_lossy(&g.stdout).trim(), "commit", "{rev}");
    }
}
