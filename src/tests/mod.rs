//! Tests of the engine through its internals (the public API is tested in `tests/`).

mod engine;
mod levelset;
mod longrun;
