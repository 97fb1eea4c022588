//! Surface construction and maintenance (Section 3): the oriented point set and its passes.

pub(crate) mod advect;
pub(crate) mod band;
pub(crate) mod cloud;
pub(crate) mod components;
pub(crate) mod coverage;
pub(crate) mod flags;
pub(crate) mod init;
pub(crate) mod lists;
pub(crate) mod near;
pub(crate) mod normals;
pub(crate) mod points;
pub(crate) mod regularize;
pub(crate) mod resample;
pub(crate) mod verlet;
