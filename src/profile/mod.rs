//! Inhalation profiles (placeholder, being written).
