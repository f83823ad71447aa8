//! Vision (placeholder while building deps)
