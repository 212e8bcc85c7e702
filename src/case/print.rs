//! The resolved case as TOML, every value shown, each default marked: what `dpisim check` prints.
//! Units are part of the key names (`end_time_s`, `diameter_min_um`).

use std::fmt::Write;

use super::LoadedCase;

/// TOML text of the resolved case; values not given in the file are marked `# default`.
pub fn resolved_toml(loaded: &LoadedCase) -> String {
    // Print the drive with the values it takes from tables filled in (Table B.1 row, CSV unit).
    let mut case = loaded.case.clone();
    case.drive = case.drive.resolved(&loaded.base_dir);
    let resolved = toml::Value::try_from(&case).unwrap_or_else(|_| toml::Value::Table(Default::default()));
    let mut out = String::new();
    if let toml::Value::Table(t) = &resolved {
        print_table(&mut out, "", t, Some(&loaded.given));
    }
    out
}

fn print_table(out: &mut String, at: &str, table: &toml::Table, given: Option<&toml::Table>) {
    let is_section = |v: &toml::Value| matches!(v, toml::Value::Table(_));
    let leaves: Vec<_> = table.iter().filter(|(_, v)| !is_section(v)).collect();
    if !leaves.is_empty() && !at.is_empty() {
        let _ = writeln!(out, "\n[{at}]");
    }
    for (key, value) in leaves {
        let marker = if given.is_some_and(|g| g.contains_key(key)) { "" } else { "  # default" };
        let _ = writeln!(out, "{key} = {value}{marker}");
    }
    for (key, value) in table.iter() {
        if let toml::Value::Table(sub) = value {
            let path = if at.is_empty() { key.clone() } else { format!("{at}.{key}") };
            let sub_given = given.and_then(|g| g.get(key)).and_then(toml::Value::as_table);
            print_table(out, &path, sub, sub_given);
        }
    }
}
