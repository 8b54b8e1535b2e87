//! lodac-envs
