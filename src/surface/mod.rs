//! Surface construction and maintenance (Section 3): the oriented point set and its passes.

pub mod advect;
pub mod band;
pub mod cloud;
pub mod coverage;
pub mod flags;
pub mod init;
pub mod lists;
pub mod near;
pub mod normals;
pub mod points;
pub mod regularize;
pub mod resample;
pub mod verlet;
