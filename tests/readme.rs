//! The README as a user reads it (issue 36): it says how to put `hangar` on the PATH,
//! every `hangar …` example in its shell blocks is a command line hangar accepts, the
//! stage graph it prints is the one `hangar dag` prints, and the paper's case it quotes
//! is what `hangar rules settings` says.

use std::path::Path;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn readme() -> String {
    std::fs::read_to_string(Path::new(ROOT).join("README.md")).unwrap()
}

/// The fenced blocks of `text` with their info string (`sh`, `yaml`, or empty).
fn blocks(text: &str) -> Vec<(String, Vec<String>)> {
    let mut out = Vec::new();
    let mut open: Option<(String, Vec<String>)> = None;
    for line in text.lines() {
        if let Some(info) = line.strip_prefix("```") {
            match open.take() {
                Some(b) => out.push(b),
                None => open = Some((info.trim().to_string(), Vec::new())),
            }
        } else if let Some((_, lines)) = open.as_mut() {
            lines.push(line.to_string());
        }
    }
    out
}

/// The words of one shell command line, quotes removed (no expansions: the examples
/// have none that matter to the parser).
fn words(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quote: Option<char> = None;
    let mut any = false;
    for c in line.chars() {
        match (quote, c) {
            (None, '\'' | '"') => {
                quote = Some(c);
                any = true;
            }
            (Some(q), c) if c == q => quote = None,
            (None, c) if c.is_whitespace() => {
                if any {
                    out.push(std::mem::take(&mut cur));
                    any = false;
                }
            }
            (_, c) => {
                cur.push(c);
                any = true;
            }
        }
    }
    if any {
        out.push(cur);
    }
    out
}

/// Each `hangar` command of the README's shell blocks, as words after `hangar`: the
/// comment cut, each command of a `&&`/`;` chain or a `for … do …; done` body taken.
/// Synopsis lines (`[OPTION]`, `a|b`, `…`) describe rather than run: they are the second
/// list, checked by [`every_flag_of_the_readmes_synopsis_is_one_hangar_has`].
fn examples() -> Vec<(String, Vec<String>)> {
    commands().0
}

fn commands() -> (Vec<(String, Vec<String>)>, Vec<String>) {
    let (mut out, mut synopsis) = (Vec::new(), Vec::new());
    for (info, lines) in blocks(&readme()) {
        if info != "sh" {
            continue;
        }
        for line in lines {
            let code = line.split(" # ").next().unwrap_or("").trim();
            for part in code.split("&&").flat_map(|p| p.split(';')) {
                let part = part.trim().trim_start_matches("do ").trim();
                let part = part.strip_prefix("HANGAR_REMOTE_MODE=write ").unwrap_or(part);
                let cmd = match part.strip_prefix("cargo run --release -- ") {
                    Some(rest) => format!("hangar {rest}"),
                    None => part.to_string(),
                };
                let Some(rest) = cmd.strip_prefix("hangar ") else { continue };
                if rest.contains(['[', '|', '…']) || rest.contains("...") {
                    synopsis.push(rest.to_string());
                    continue;
                }
                out.push((cmd.clone(), words(rest).into_iter().map(|w| w.replace("$a", "0.1")).collect()));
            }
        }
    }
    (out, synopsis)
}

#[test]
fn the_readme_says_how_to_install_hangar() {
    let text = readme();
    let sh: Vec<String> = blocks(&text).into_iter().filter(|(i, _)| i == "sh").flat_map(|(_, l)| l).collect();
    assert!(
        sh.iter().any(|l| l.trim_start().starts_with("cargo install --path . --locked")),
        "a shell block installs `hangar` onto the PATH"
    );
    // What it installs is the binary the examples call.
    assert!(Path::new(env!("CARGO_BIN_EXE_hangar")).file_name().is_some_and(|n| n == "hangar"));
}

#[test]
fn every_hangar_example_in_the_readme_is_a_command_hangar_accepts() {
    let examples = examples();
    assert!(examples.len() >= 20, "the README's examples were found: {}", examples.len());
    let refused: Vec<String> = examples
        .iter()
        .filter_map(|(line, args)| {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            hangar::cli::parses(&args).err().map(|e| format!("`{line}`: {}", e.lines().next().unwrap_or("")))
        })
        .collect();
    assert!(refused.is_empty(), "README examples hangar refuses:\n{}", refused.join("\n"));
}

/// The README prints the default pipeline's graph: it must be what `hangar dag` says.
#[test]
fn the_readmes_stage_graph_is_the_one_hangar_prints() {
    let text = readme();
    let shown = blocks(&text)
        .into_iter()
        .find(|(info, lines)| info.is_empty() && lines.first().is_some_and(|l| l.starts_with("variants (")))
        .map(|(_, lines)| lines.join("\n") + "\n")
        .expect("the README shows `hangar dag`'s output");
    let cache = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hangar"))
        .args(["--cache-dir", cache.path().to_str().unwrap(), "dag"])
        .current_dir(ROOT)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout), shown);
}

/// The paper's case as the README quotes it.
#[test]
fn the_readmes_rules_example_prints_what_it_says() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hangar"))
        .args(["rules", "settings", "--db", "examples/rules", "--mach", "0.65", "--altitude", "0", "--length", "30"])
        .current_dir(ROOT)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let readme = readme();
    for (quoted, printed) in [
        ("rule set `fun3d-des-sea-level`", "rule set fun3d-des-sea-level"),
        ("a 340.29 m/s", "a 340.29 m/s"),
        ("U 221.19 m/s", "U 221.19 m/s"),
        ("first cell of 2.37e-6 m", "y(y+) 2.373e-6 m"),
        ("4.7e-6 m", "4.7000e-6"),
    ] {
        assert!(readme.contains(quoted), "the README quotes `{quoted}`");
        assert!(text.contains(printed), "`{printed}` in:\n{text}");
    }
}

/// `hangar <words> --help`, which must succeed.
fn help(words: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hangar")).args(words).arg("--help").output().unwrap();
    assert!(out.status.success(), "`hangar {} --help`: {}", words.join(" "), String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A synopsis line (`hangar push|pull [PIPELINE] [--only STAGE...]`) names subcommands
/// hangar has, and each `--flag` it shows is one of theirs.
#[test]
fn every_flag_of_the_readmes_synopsis_is_one_hangar_has() {
    let (_, synopsis) = commands();
    assert!(synopsis.len() >= 20, "the README's synopsis lines were found: {}", synopsis.len());
    let mut missing = Vec::new();
    for line in &synopsis {
        let words: Vec<&str> = line.split_whitespace().collect();
        // The subcommand path: leading lower-case words, each maybe `a|b`.
        let path: Vec<&str> = words
            .iter()
            .take_while(|w| w.chars().all(|c| c.is_ascii_lowercase() || c == '|' || c == '-') && !w.starts_with('-'))
            .copied()
            .collect();
        let alternatives: Vec<Vec<&str>> = match path.as_slice() {
            [] => vec![vec![]],
            [first, rest @ ..] => first
                .split('|')
                .flat_map(|f| {
                    let tails: Vec<&str> = rest.first().map_or(vec![], |r| r.split('|').collect());
                    if tails.is_empty() {
                        vec![vec![f]]
                    } else {
                        tails.into_iter().map(|t| vec![f, t]).collect()
                    }
                })
                .collect(),
        };
        let flags: Vec<String> = words
            .iter()
            .flat_map(|w| w.split('|'))
            .map(|w| w.trim_matches(|c| c == '[' || c == ']' || c == '.'))
            .filter(|w| w.starts_with("--") && w.len() > 2)
            .map(|w| w.split('=').next().unwrap_or(w).to_string())
            .collect();
        for alt in alternatives {
            let text = help(&alt);
            let global = help(&[]);
            for f in &flags {
                if !text.contains(f.as_str()) && !global.contains(f.as_str()) {
                    missing.push(format!("`hangar {line}`: `hangar {}` has no {f}", alt.join(" ")));
                }
            }
        }
    }
    assert!(missing.is_empty(), "{}", missing.join("\n"));
}

/// The shell block under the README heading `heading`, a command a line (comments cut,
/// a synopsis's `[a|b]` options dropped: what is left runs as written).
fn block_under(heading: &str) -> Vec<String> {
    let text = readme();
    let after = text.split(&format!("\n## {heading}\n")).nth(1).expect("the README has the heading");
    let (_, lines) = blocks(after).into_iter().find(|(i, _)| i == "sh").expect("a shell block under it");
    lines
        .iter()
        .map(|l| {
            let code = l.split(" # ").next().unwrap_or("").trim();
            code.split_whitespace().filter(|w| !w.starts_with('[')).collect::<Vec<_>>().join(" ")
        })
        .filter(|l| !l.is_empty())
        .collect()
}

/// "Trying a variation", every line run as written by `sh` in a workspace whose pipeline
/// has the params it names (`alpha`, `train.epochs`, `train.preset`), with `hangar` on
/// the PATH: each command succeeds, in order.
#[test]
fn the_readmes_variation_commands_run_as_written() {
    let ws = tempfile::tempdir().unwrap();
    let w = |rel: &str, text: &str| {
        let p = ws.path().join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    };
    w(".hangar.yaml", "");
    w("variation.yaml", "train: { epochs: 40 }\n");
    w(
        "pipelines/default.yaml",
        r#"
params: { alpha: 0.05, train: { epochs: 12, preset: small } }
metrics: [build/m.json]
stages:
  train:
    run: echo ${params.train.epochs} ${params.train.preset} > ${out}
    outs: [build/train.txt]
  calibrate:
    deps: [train]
    run: |
      echo "{\"alpha\": ${params.alpha}, \"lines\": $(cat ${deps} | wc -l)}" > ${out}
    outs: [build/m.json]
"#,
    );
    let bin = Path::new(env!("CARGO_BIN_EXE_hangar")).parent().unwrap();
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    let lines = block_under("Trying a variation");
    assert!(lines.len() >= 10, "{lines:?}");
    for line in &lines {
        let out = std::process::Command::new("sh")
            .args(["-c", line])
            .current_dir(ws.path())
            .env("PATH", &path)
            .env_remove("HANGAR_CACHE")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "`{line}` as the README writes it failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
