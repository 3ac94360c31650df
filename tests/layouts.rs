//! The README's sample-layout tables are the contract with C and Python readers: pin every
//! size, alignment, field offset and type to them.

use crate::util::repo_path;
use auvmpc::ipc::{
    Command, CommandHeader, ControlRequest, ControlResponse, ControllerEntry, Estimate, NodeStatus, PlanText,
    PlantState, Supervisor, SwitchEvent,
};
use std::collections::BTreeMap;
use std::mem::{align_of, offset_of, size_of};

/// (field, offset, type) rows of one table.
type Fields = Vec<(String, usize, String)>;

/// (size, align, fields) of each type name, as the README tables say.
fn readme_layouts() -> BTreeMap<String, (usize, usize, Fields)> {
    let text = std::fs::read_to_string(repo_path("README.md")).unwrap();
    let mut layouts = BTreeMap::new();
    let mut current: Option<String> = None;
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("#### `auvmpc::") {
            let name = rest.split('`').next().unwrap().to_owned();
            let tail = rest.rsplit("size ").next().unwrap();
            let numbers: Vec<usize> =
                tail.split(|c: char| !c.is_ascii_digit()).filter_map(|n| n.parse().ok()).collect();
            assert_eq!(numbers.len(), 2, "heading of {name} must end in `size N, align M`");
            layouts.insert(name.clone(), (numbers[0], numbers[1], Vec::new()));
            current = Some(name);
        } else if line.starts_with('#') {
            current = None;
        } else if let Some(name) = &current
            && line.starts_with("| ")
            && !line.starts_with("| field")
        {
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            let (field, offset, ty) = (cells[1], cells[2], cells[3]);
            layouts.get_mut(name).unwrap().2.push((field.to_owned(), offset.parse().unwrap(), ty.to_owned()));
        }
    }
    layouts
}

macro_rules! layout {
    ($t:ident { $($field:ident : $ty:literal),* $(,)? }) => {{
        // Destructuring names every field: adding one without listing it here fails to compile.
        let _ = |v: $t| { let $t { $($field: _),* } = v; };
        (stringify!($t).to_owned(), size_of::<$t>(), align_of::<$t>(), vec![$((stringify!($field).to_owned(), offset_of!($t, $field), $ty.to_owned())),*])
    }};
}

#[test]
fn readme_tables_match_the_compiled_layouts() {
    let compiled = [
        layout!(PlantState {
            layout_version: "u32",
            flags: "u32",
            tick: "u64",
            time: "f64",
            state: "[f64; 6]",
            applied: "[f64; 3]",
            applied_by: "u32",
            padding: "u32"
        }),
        layout!(Estimate {
            layout_version: "u32",
            filter: "u32",
            tick: "u64",
            estimate: "[f64; 6]",
            applied_previous: "[f64; 3]",
            reference: "[f64; 6]",
            disturbance: "[f64; 3]"
        }),
        layout!(CommandHeader { controller_id: "u32", generation: "u32" }),
        layout!(Command {
            layout_version: "u32",
            status: "u32",
            tick: "u64",
            tau: "[f64; 3]",
            delta: "[f64; 3]",
            compute_ns: "u64",
            solve_ns: "u64",
            iterations: "u32",
            scheme: "u32"
        }),
        layout!(Supervisor {
            layout_version: "u32",
            mode: "u32",
            active_id: "u32",
            generation: "u32",
            ticks: "u64",
            effective_tick: "u64",
            reason: "u32",
            registry: "u32",
            plant_pid: "u32",
            estimator_pid: "u32",
            link_pid: "u32",
            controllers: "u32",
            controller_ids: "[u32; 12]",
            controller_pids: "[u32; 12]"
        }),
        layout!(SwitchEvent {
            layout_version: "u32",
            reason: "u32",
            tick: "u64",
            from: "u32",
            to: "u32",
            time_ns: "u64"
        }),
        layout!(ControlRequest {
            layout_version: "u32",
            op: "u32",
            request_id: "u64",
            id: "u32",
            scheme: "u32",
            at_tick: "u64",
            flags: "u32",
            padding: "u32"
        }),
        layout!(ControllerEntry {
            id: "u32",
            scheme: "u32",
            role: "u32",
            pid: "u32",
            last_tick: "u64",
            p99_ns: "u64",
            linked: "u32",
            padding: "u32",
            host: "[u8; 32]"
        }),
        layout!(ControlResponse {
            layout_version: "u32",
            status: "u32",
            request_id: "u64",
            count: "u32",
            active_id: "u32",
            tick: "u64",
            controllers: "[ControllerEntry; 12]",
            message: "[u8; 240]"
        }),
        layout!(NodeStatus {
            layout_version: "u32",
            role: "u32",
            id: "u32",
            phase: "u32",
            tick: "u64",
            pid: "u32",
            scheme: "u32",
            misses: "u64",
            rejected: "u64",
            p99_ns: "u64",
            linked: "u32",
            padding: "u32",
            host: "[u8; 32]"
        }),
        layout!(PlanText { layout_version: "u32", len: "u32", text: "[u8; 16384]" }),
    ];
    let readme = readme_layouts();
    assert_eq!(readme.len(), compiled.len(), "one README table per sample type: {:?}", readme.keys());
    for (name, size, align, fields) in compiled {
        let (doc_size, doc_align, doc_fields) =
            readme.get(&name).unwrap_or_else(|| panic!("README has no table for {name}"));
        assert_eq!((size, align), (*doc_size, *doc_align), "{name}: size and alignment");
        assert_eq!(&fields, doc_fields, "{name}: fields, offsets and types");
        // No implicit padding: the fields tile the struct.
        let width = |ty: &str| match ty {
            "u32" => 4,
            "u64" | "f64" => 8,
            "[f64; 3]" => 24,
            "[f64; 6]" => 48,
            "[ControllerEntry; 12]" => 12 * size_of::<ControllerEntry>(),
            "[u8; 240]" => 240,
            "[u8; 32]" => 32,
            "[u32; 12]" => 48,
            "[u8; 16384]" => 16384,
            other => panic!("unknown type {other}"),
        };
        let mut end = 0;
        for (field, offset, ty) in &fields {
            assert_eq!(*offset, end, "{name}.{field} follows the previous field without a gap");
            end = offset + width(ty);
        }
        assert_eq!(end, size, "{name}: no trailing padding");
    }
}

#[test]
fn type_names_are_the_documented_ones() {
    use iceoryx2::prelude::ZeroCopySend;
    assert_eq!(type_name_of::<PlantState>(), "auvmpc::PlantState");
    assert_eq!(type_name_of::<Estimate>(), "auvmpc::Estimate");
    assert_eq!(type_name_of::<Command>(), "auvmpc::Command");
    assert_eq!(type_name_of::<CommandHeader>(), "auvmpc::CommandHeader");
    assert_eq!(type_name_of::<Supervisor>(), "auvmpc::Supervisor");
    assert_eq!(type_name_of::<NodeStatus>(), "auvmpc::NodeStatus");
    assert_eq!(type_name_of::<SwitchEvent>(), "auvmpc::SwitchEvent");
    assert_eq!(type_name_of::<ControlRequest>(), "auvmpc::ControlRequest");
    assert_eq!(type_name_of::<ControllerEntry>(), "auvmpc::ControllerEntry");
    assert_eq!(type_name_of::<ControlResponse>(), "auvmpc::ControlResponse");
    assert_eq!(type_name_of::<PlanText>(), "auvmpc::PlanText");

    fn type_name_of<T: ZeroCopySend>() -> &'static str {
        // SAFETY: this only reads the name; the layout it vouches for is what the test above
        // checks.
        unsafe { <T as ZeroCopySend>::type_name() }
    }
}
