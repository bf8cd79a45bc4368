//! `DIR/commissioning.html`: what commissioning fitted, refused, chose and predicted.

use tms_evaluation::Commissioning;

pub fn html(c: &Commissioning) -> String {
    format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>Commissioning</title></head><body><pre>{}</pre></body></html>",
        crate::commission::summary(c)
    )
}
