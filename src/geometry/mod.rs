//! Geometry (placeholder, being written).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)] pub struct GeometryConfig {}
impl GeometryConfig { pub fn validate(&self, _at:&str, _b:&std::path::Path, _p:&mut crate::case::Problems){} }
