//! Launch files: which processes make up a run, with which arguments.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

/// The launch file `mineloop run` uses unless `--launch` names another.
pub const DEFAULT_LAUNCH: &str = include_str!("../launch/closed-loop.toml");

/// A launch description.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    /// Processes, started in order.
    pub node: Vec<Node>,
}

/// One process of a launch.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Node {
    /// Name used in logs and errors.
    pub name: String,
    /// Binary: a MineLoop binary name (found next to `mineloop`) or a path.
    pub exec: String,
    /// `sim`, `policy`, `recorder` or `other`.
    #[serde(default = "other")]
    pub role: String,
    /// Arguments, with `{substitutions}`.
    #[serde(default)]
    pub args: Vec<String>,
}

fn other() -> String {
    "other".into()
}

/// A launch file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// Unreadable file.
    #[error("launch file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Invalid TOML or schema.
    #[error("launch file {origin}: {message}")]
    Parse {
        /// File or `built-in`.
        origin: String,
        /// What is wrong, with field and line.
        message: String,
    },
    /// A semantic problem.
    #[error("launch file {origin}: {message}")]
    Invalid {
        /// File or `built-in`.
        origin: String,
        /// What is wrong.
        message: String,
    },
}

const ROLES: &[&str] = &["sim", "policy", "recorder", "other"];

impl LaunchFile {
    /// Reads a launch file, or the built-in one when `path` is `None`.
    pub fn load(path: Option<&Path>) -> Result<LaunchFile, LaunchError> {
        match path {
            None => LaunchFile::parse(DEFAULT_LAUNCH, "built-in closed-loop.toml"),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|source| LaunchError::Read {
                    path: p.display().to_string(),
                    source,
                })?;
                LaunchFile::parse(&text, &p.display().to_string())
            }
        }
    }

    /// Parses and checks a launch description.
    pub fn parse(text: &str, origin: &str) -> Result<LaunchFile, LaunchError> {
        let lf: LaunchFile = toml::from_str(text).map_err(|e| LaunchError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let invalid = |message: String| LaunchError::Invalid {
            origin: origin.to_string(),
            message,
        };
        for (i, n) in lf.node.iter().enumerate() {
            if !ROLES.contains(&n.role.as_str()) {
                return Err(invalid(format!(
                    "node[{i}] ({}): field `role` is {:?}; expected one of {}",
                    n.name,
                    n.role,
                    ROLES.join(", ")
                )));
            }
            if lf.node[..i].iter().any(|o| o.name == n.name) {
                return Err(invalid(format!(
                    "node[{i}]: field `name` {:?} is used twice",
                    n.name
                )));
            }
        }
        if lf.node.iter().filter(|n| n.role == "sim").count() != 1 {
            return Err(invalid("exactly one node must have role = \"sim\"".into()));
        }
        Ok(lf)
    }
}

/// Fills `{name}` substitutions; an unknown substitution is an error naming it.
pub fn expand(arg: &str, vars: &BTreeMap<&str, String>, node: &str) -> Result<String, String> {
    let mut out = String::new();
    let mut rest = arg;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let after = &rest[open + 1..];
        let Some(close) = after.find('}') else {
            return Err(format!("node {node}: unclosed '{{' in argument {arg:?}"));
        };
        let name = &after[..close];
        match vars.get(name) {
            Some(v) => out.push_str(v),
            None => {
                return Err(format!(
                    "node {node}: unknown substitution {{{name}}} in argument {arg:?} (known: {})",
                    vars.keys().copied().collect::<Vec<_>>().join(", ")
                ));
            }
        }
        rest = &after[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_parses_with_three_roles() {
        let lf = LaunchFile::load(None).expect("built-in");
        let roles: Vec<&str> = lf.node.iter().map(|n| n.role.as_str()).collect();
        assert_eq!(roles, ["sim", "recorder", "policy"]);
    }

    #[test]
    fn bad_role_and_unknown_field_are_named() {
        let bad = "[[node]]\nname='a'\nexec='x'\nrole='boss'\n";
        let e = LaunchFile::parse(bad, "l.toml")
            .expect_err("bad role")
            .to_string();
        assert!(
            e.contains("role") && e.contains("boss") && e.contains("l.toml"),
            "{e}"
        );
        let unknown = "[[node]]\nname='a'\nexec='x'\nrole='sim'\ncolour='red'\n";
        let e = LaunchFile::parse(unknown, "l.toml")
            .expect_err("unknown")
            .to_string();
        assert!(e.contains("colour"), "{e}");
    }

    #[test]
    fn substitutions_expand_and_unknown_ones_fail() {
        let mut vars = BTreeMap::new();
        vars.insert("session", "s1".to_string());
        assert_eq!(
            expand("--x={session}/y", &vars, "n").expect("ok"),
            "--x=s1/y"
        );
        let e = expand("{nope}", &vars, "n").expect_err("unknown");
        assert!(e.contains("{nope}"), "{e}");
    }
}
