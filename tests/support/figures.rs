#![allow(dead_code)] // each test binary uses its part
//! Every figure a report writes, looked at as a reader would: rendered to PNG by an SVG
//! renderer no one here wrote (`rsvg-convert`, Debian's librsvg2-bin, which `.ci/run`
//! installs), and read for a title and labelled axes.

use std::path::{Path, PathBuf};
use std::process::Command;

/// One `<text>` element: its attributes and its text.
struct Text {
    attributes: String,
    content: String,
}

fn texts(svg: &str) -> Vec<Text> {
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(start) = rest.find("<text") {
        let after = &rest[start + 5..];
        let Some(open_end) = after.find('>') else { break };
        let Some(close) = after.find("</text>") else { break };
        out.push(Text {
            attributes: after[..open_end].to_owned(),
            content: after[open_end + 1..close].trim().to_owned(),
        });
        rest = &after[close..];
    }
    out
}

fn attribute(t: &Text, name: &str) -> Option<f64> {
    let key = format!(" {name}=\"");
    let at = t.attributes.find(&key)? + key.len();
    t.attributes[at..].split('"').next()?.parse().ok()
}

/// Every `.svg` under `dir`, following links (an experiment's `latest`).
pub fn svgs(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(svgs(&path));
        } else if path.extension().is_some_and(|e| e == "svg") {
            out.push(path);
        }
    }
    out.sort();
    out
}

/// Renders `svg` to PNG with rsvg-convert and checks what a reader needs: a title (a centred
/// text of at least three words in the top 40 px), and either y-axis labels (rotated texts)
/// that each name a unit in brackets, a ratio (" / ") or a rate, or — a heat map — labels of
/// its rows and columns. Panics naming the figure and what it lacks.
pub fn check_figure(svg: &Path) {
    let png = svg.with_extension("png");
    let out = Command::new("rsvg-convert").arg("-o").arg(&png).arg(svg).output().unwrap_or_else(|e| {
        panic!("rsvg-convert ({e}): install librsvg2-bin (.ci/run does) to render {}", svg.display())
    });
    assert!(out.status.success(), "{}: rsvg-convert: {}", svg.display(), String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 1000, "{}: no PNG", svg.display());
    std::fs::remove_file(&png).unwrap();

    let text = std::fs::read_to_string(svg).unwrap();
    let all = texts(&text);
    let title = all.iter().find(|t| {
        t.attributes.contains("text-anchor=\"middle\"")
            && attribute(t, "y").is_some_and(|y| y < 40.0)
            && t.content.split_whitespace().count() >= 3
    });
    assert!(title.is_some(), "{}: no title", svg.display());
    let y_labels: Vec<&Text> = all.iter().filter(|t| t.attributes.contains("rotate(")).collect();
    if y_labels.is_empty() {
        // A heat map: its rows and columns are its axes.
        let labels = all.iter().filter(|t| t.content.chars().any(char::is_alphabetic)).count();
        assert!(labels >= 4, "{}: neither axis labels nor row and column labels", svg.display());
        return;
    }
    for label in y_labels {
        let c = &label.content;
        let unit = (c.contains('[') && c.contains(']')) || c.contains(" / ") || c.contains("rate");
        assert!(unit, "{}: the axis label {c:?} names no unit", svg.display());
    }
}

/// [`check_figure`] on every figure under `dir`; returns how many there were.
pub fn check_figures(dir: &Path) -> usize {
    let all = svgs(dir);
    for svg in &all {
        check_figure(svg);
    }
    all.len()
}
