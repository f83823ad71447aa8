//! Compiled-in controllers, by name: what `start NAME` picks from.

use crate::controller::Controller;

/// A constructor of a controller.
pub type Constructor = fn() -> Box<dyn Controller>;

/// The controllers compiled into this firmware.
#[derive(Clone, Default)]
pub struct Registry {
    entries: Vec<(&'static str, &'static str, Constructor)>,
}

impl core::fmt::Debug for Registry {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_list()
            .entries(self.entries.iter().map(|e| e.0))
            .finish()
    }
}

impl Registry {
    /// An empty registry.
    pub fn new() -> Self {
        Registry::default()
    }

    /// Adds a controller under `name` with a one-line description.
    pub fn register(
        &mut self,
        name: &'static str,
        about: &'static str,
        ctor: Constructor,
    ) -> &mut Self {
        self.entries.retain(|e| e.0 != name);
        self.entries.push((name, about, ctor));
        self
    }

    /// A fresh instance of the controller called `name`.
    pub fn create(&self, name: &str) -> Option<Box<dyn Controller>> {
        self.entries.iter().find(|e| e.0 == name).map(|e| (e.2)())
    }

    /// Every (name, description).
    pub fn list(&self) -> impl Iterator<Item = (&'static str, &'static str)> + '_ {
        self.entries.iter().map(|e| (e.0, e.1))
    }
}
