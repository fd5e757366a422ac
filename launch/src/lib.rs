//! mineloop-launch
