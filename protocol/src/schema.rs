//! Schemas for MCAP and Foxglove: the `FileDescriptorSet` of each message,
//! holding the file that defines it and every file that file imports.

use std::collections::{BTreeSet, HashMap};
use std::sync::OnceLock;

use prost::Message;
use prost_types::{FileDescriptorProto, FileDescriptorSet};

/// The compiled descriptor set of every `.proto` file of the protocol.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/file_descriptor_set.bin"));

fn all_files() -> &'static HashMap<String, FileDescriptorProto> {
    static FILES: OnceLock<HashMap<String, FileDescriptorProto>> = OnceLock::new();
    FILES.get_or_init(|| {
        // The set is produced by our own build script; failing to decode it
        // would be a build defect, so an empty map is the honest fallback and
        // `descriptor_set_for` then reports every message as unknown.
        FileDescriptorSet::decode(FILE_DESCRIPTOR_SET)
            .map(|set| {
                set.file
                    .into_iter()
                    .map(|f| (f.name().to_string(), f))
                    .collect()
            })
            .unwrap_or_default()
    })
}

fn file_defining(full_name: &str) -> Option<&'static FileDescriptorProto> {
    all_files().values().find(|f| {
        let pkg = f.package();
        full_name
            .strip_prefix(pkg)
            .and_then(|rest| rest.strip_prefix('.'))
            .is_some_and(|msg| f.message_type.iter().any(|m| m.name() == msg))
    })
}

/// The encoded `FileDescriptorSet` for message `full_name` (e.g.
/// `foxglove.PointCloud`), or `None` when the protocol has no such message.
/// Files are ordered dependencies first, as MCAP readers expect.
pub fn descriptor_set_for(full_name: &str) -> Option<Vec<u8>> {
    let root = file_defining(full_name)?;
    let mut ordered: Vec<FileDescriptorProto> = Vec::new();
    let mut seen = BTreeSet::new();
    fn visit(
        f: &FileDescriptorProto,
        seen: &mut BTreeSet<String>,
        ordered: &mut Vec<FileDescriptorProto>,
    ) {
        if !seen.insert(f.name().to_string()) {
            return;
        }
        for dep in &f.dependency {
            if let Some(d) = all_files().get(dep) {
                visit(d, seen, ordered);
            }
        }
        ordered.push(f.clone());
    }
    visit(root, &mut seen, &mut ordered);
    Some(FileDescriptorSet { file: ordered }.encode_to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_schema_resolves_with_its_imports() {
        for t in crate::keys::all_topics() {
            let name = t.schema_name();
            let bytes = descriptor_set_for(name).unwrap_or_else(|| panic!("{name}"));
            let set = FileDescriptorSet::decode(bytes.as_slice()).expect("decodes");
            let names: Vec<&str> = set.file.iter().map(|f| f.name()).collect();
            // Every import of every file is present before the file itself.
            for (i, f) in set.file.iter().enumerate() {
                for dep in &f.dependency {
                    let pos = names.iter().position(|n| n == dep);
                    assert!(pos.is_some_and(|p| p < i), "{dep} missing for {}", f.name());
                }
            }
        }
    }

    #[test]
    fn unknown_message_has_no_schema() {
        assert!(descriptor_set_for("mineloop.v1.Nope").is_none());
        assert!(descriptor_set_for("foxglove.Nope").is_none());
    }
}
