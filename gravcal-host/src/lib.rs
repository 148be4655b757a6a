//! GravCal on a host computer: everything that needs `std`.
//!
//! | module | what |
//! |---|---|
//! | [`atomic`] | write-to-temporary-then-rename output files |
//! | [`heads_blob`] | heads-blob writers with `Vec`, int8 calibration, seeded synthetic heads |
pub mod atomic;
pub mod heads_blob;
