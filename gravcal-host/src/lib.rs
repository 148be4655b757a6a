//! GravCal on a host computer: everything that needs `std`.
//!
//! | module | what |
//! |---|---|
//! | [`atomic`] | write-to-temporary-then-rename output files |
pub mod atomic;
