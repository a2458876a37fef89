//! The wire protocol, re-exported from [`vega_proto::wire`] (its one definition, shared with the worker's
//! lease loop, which must not depend on this crate).

pub use vega_proto::wire::*;
