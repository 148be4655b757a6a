//! Helpers shared by the workspace-level integration tests in `tests/tests/`.
