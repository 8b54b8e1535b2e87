//! lodac-log
