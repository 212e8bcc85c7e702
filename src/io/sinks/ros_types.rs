//! The ROS 2 message types dpisim publishes, as REP-2016 type descriptions, and their type hashes
//! (`RIHS01_<sha256 hex>`), computed here from the descriptions (nothing is copied in).
//!
//! REP-2016 (ROS Interface Hashing Standard, version 1), as rosidl_generator_type_description
//! implements it: the hash is SHA-256 over the JSON text of
//!
//! ```text
//! {"type_description": {"type_name": T, "fields": [F, ...]},
//!  "referenced_type_descriptions": [{"type_name": R, "fields": [...]}, ...]}
//! ```
//!
//! with each field `{"name": N, "type": {"type_id": I, "capacity": C, "string_capacity": S,
//! "nested_type_name": M}}` (no `default_value`), the referenced types being every type reached
//! through nested fields, recursively, once each, sorted by name; keys in that order, Python's
//! `json.dumps` separators `", "` and `": "`, ASCII. `type_id` is the
//! `type_description_interfaces/msg/FieldType` code: the element type (UINT8 3, UINT32 7,
//! INT32 6, DOUBLE 11, BOOLEAN 15, STRING 17, NESTED_TYPE 1) plus 48 for a fixed array, 96 for a
//! bounded and 144 for an unbounded sequence. Constants do not enter the description.
//!
//! The hashes are checked against published values in the tests below.

use sha2::{Digest, Sha256};

/// `type_description_interfaces/msg/FieldType` codes used here.
pub mod field_type {
    pub const NESTED_TYPE: u8 = 1;
    pub const UINT8: u8 = 3;
    pub const INT32: u8 = 6;
    pub const UINT32: u8 = 7;
    pub const DOUBLE: u8 = 11;
    pub const BOOLEAN: u8 = 15;
    pub const STRING: u8 = 17;
    /// Added to an element type for an unbounded sequence (`T[]`).
    pub const UNBOUNDED_SEQUENCE: u8 = 144;
}

/// One field: its name, `type_id` and the nested type's name ("" for a primitive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    pub type_id: u8,
    pub nested: Option<&'static TypeDescription>,
}

/// A message type: `pkg/msg/Name` and its fields in .msg order.
#[derive(Debug, PartialEq, Eq)]
pub struct TypeDescription {
    pub type_name: &'static str,
    pub fields: &'static [Field],
}

const fn prim(name: &'static str, type_id: u8) -> Field {
    Field { name, type_id, nested: None }
}

const fn nested(name: &'static str, type_id: u8, t: &'static TypeDescription) -> Field {
    Field { name, type_id, nested: Some(t) }
}

use field_type::*;

pub static FLOAT64: TypeDescription = TypeDescription { type_name: "std_msgs/msg/Float64", fields: &[prim("data", DOUBLE)] };

pub static STRING_MSG: TypeDescription = TypeDescription { type_name: "std_msgs/msg/String", fields: &[prim("data", STRING)] };

pub static TIME: TypeDescription = TypeDescription {
    type_name: "builtin_interfaces/msg/Time",
    fields: &[prim("sec", INT32), prim("nanosec", UINT32)],
};

pub static HEADER: TypeDescription = TypeDescription {
    type_name: "std_msgs/msg/Header",
    fields: &[nested("stamp", NESTED_TYPE, &TIME), prim("frame_id", STRING)],
};

pub static POINT_FIELD: TypeDescription = TypeDescription {
    type_name: "sensor_msgs/msg/PointField",
    fields: &[prim("name", STRING), prim("offset", UINT32), prim("datatype", UINT8), prim("count", UINT32)],
};

pub static POINT_CLOUD2: TypeDescription = TypeDescription {
    type_name: "sensor_msgs/msg/PointCloud2",
    fields: &[
        nested("header", NESTED_TYPE, &HEADER),
        prim("height", UINT32),
        prim("width", UINT32),
        nested("fields", NESTED_TYPE + UNBOUNDED_SEQUENCE, &POINT_FIELD),
        prim("is_bigendian", BOOLEAN),
        prim("point_step", UINT32),
        prim("row_step", UINT32),
        prim("data", UINT8 + UNBOUNDED_SEQUENCE),
        prim("is_dense", BOOLEAN),
    ],
};

impl TypeDescription {
    /// Every type reached through nested fields, recursively, once each, sorted by name.
    pub fn referenced(&'static self) -> Vec<&'static TypeDescription> {
        let mut out: Vec<&'static TypeDescription> = Vec::new();
        let mut todo: Vec<&'static TypeDescription> = self.fields.iter().filter_map(|f| f.nested).collect();
        while let Some(t) = todo.pop() {
            if !out.iter().any(|o| o.type_name == t.type_name) {
                out.push(t);
                todo.extend(t.fields.iter().filter_map(|f| f.nested));
            }
        }
        out.sort_by_key(|t| t.type_name);
        out
    }

    /// The canonical JSON text the hash is taken over (module doc).
    pub fn hashable_json(&'static self) -> String {
        fn individual(t: &TypeDescription) -> String {
            let fields: Vec<String> = t
                .fields
                .iter()
                .map(|f| {
                    format!(
                        "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"{}\"}}}}",
                        f.name,
                        f.type_id,
                        f.nested.map_or("", |n| n.type_name)
                    )
                })
                .collect();
            format!("{{\"type_name\": \"{}\", \"fields\": [{}]}}", t.type_name, fields.join(", "))
        }
        let referenced: Vec<String> = self.referenced().into_iter().map(individual).collect();
        format!("{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}", individual(self), referenced.join(", "))
    }

    /// `RIHS01_` and the SHA-256 of [`TypeDescription::hashable_json`], lowercase hex.
    pub fn rihs01(&'static self) -> String {
        let digest = Sha256::digest(self.hashable_json().as_bytes());
        let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
        format!("RIHS01_{hex}")
    }

    /// The DDS type name: `std_msgs/msg/Float64` -> `std_msgs::msg::dds_::Float64_`.
    pub fn dds_type_name(&self) -> String {
        let mut parts = self.type_name.rsplitn(2, '/');
        let name = parts.next().unwrap_or_default();
        let prefix = parts.next().unwrap_or_default().replace('/', "::");
        format!("{prefix}::dds_::{name}_")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Published hashes: the rosidl-generated C sources of the ROS 2 Kilted message packages
    // vendored in github.com/hpmicro/hpm_sdk (commit a52d08d1), under middleware/microros/kilted/
    // include/: std_msgs/std_msgs/msg/detail/float64__description.c (705ba9c3...),
    // std_msgs/std_msgs/msg/detail/string__description.c (df668c74..., also the chatter example
    // of ros2/rmw_zenoh docs/design.md), sensor_msgs/sensor_msgs/msg/detail/
    // point_cloud2__description.c (9198cabf..., and the EXPECTED_HASH there of
    // builtin_interfaces/msg/Time b106235e... and std_msgs/msg/Header f49fb3ae...).
    #[test]
    fn type_hashes_are_the_published_rep2016_hashes() {
        assert_eq!(FLOAT64.rihs01(), "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a");
        assert_eq!(STRING_MSG.rihs01(), "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18");
        assert_eq!(POINT_CLOUD2.rihs01(), "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5");
        assert_eq!(TIME.rihs01(), "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197");
        assert_eq!(HEADER.rihs01(), "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01");
    }

    #[test]
    fn dds_type_names_follow_rosidl() {
        assert_eq!(FLOAT64.dds_type_name(), "std_msgs::msg::dds_::Float64_");
        assert_eq!(POINT_CLOUD2.dds_type_name(), "sensor_msgs::msg::dds_::PointCloud2_");
        let names: Vec<_> = POINT_CLOUD2.referenced().iter().map(|t| t.type_name).collect();
        assert_eq!(names, ["builtin_interfaces/msg/Time", "sensor_msgs/msg/PointField", "std_msgs/msg/Header"]);
    }
}
