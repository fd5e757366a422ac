//! mineloop-tests
