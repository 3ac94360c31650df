//! `[experiment.grid]`: an experiment's scenario cells as the product of three axes — the
//! set-point distance, the yaw-rate limit and the current — each cell written as the keys it
//! sets, exactly as a listed `[[experiment.cells]]` entry would be (so everything downstream,
//! the run names, `--resume`, the shards, sees ordinary cells).

use super::schema::{CellConfig, Config, GridConfig, UNLIMITED_YAW_RATE};

/// The cells an experiment runs: `[[experiment.cells]]` as listed, or the product of
/// `[experiment.grid]` (distance slowest, current fastest).
pub fn experiment_cells(config: &Config) -> Vec<CellConfig> {
    match &config.experiment.grid {
        None => config.experiment.cells.clone(),
        Some(grid) => grid_cells(config, grid),
    }
}

/// Cell `index` of [`experiment_cells`], built alone (a run needs only its own: building all of
/// them for each of an envelope's 32 400 runs was most of its start-up).
pub fn experiment_cell(config: &Config, index: usize) -> Option<CellConfig> {
    let Some(grid) = &config.experiment.grid else { return config.experiment.cells.get(index).cloned() };
    let count = grid.setpoint_scale.len() * grid.yaw_rate_max.len() * grid.current_speed.len();
    (index < count).then(|| {
        let (d, l, c) = grid_position(grid, index);
        cell(config, grid, grid.setpoint_scale[d], grid.yaw_rate_max[l], grid.current_speed[c])
    })
}

/// One cell per (distance, limit, current) of `grid`, over the scenario of `config`.
fn grid_cells(config: &Config, grid: &GridConfig) -> Vec<CellConfig> {
    let mut cells = Vec::new();
    for &scale in &grid.setpoint_scale {
        for &limit in &grid.yaw_rate_max {
            for &speed in &grid.current_speed {
                cells.push(cell(config, grid, scale, limit, speed));
            }
        }
    }
    cells
}

/// The cell at set-point scale `scale`, limit `limit` (rad/s, ∞ = none) and current `speed`
/// (m/s).
fn cell(config: &Config, grid: &GridConfig, scale: f64, limit: f64, speed: f64) -> CellConfig {
    let s = &config.scenario;
    let (start, goal) = (s.initial_position, s.setpoint_position);
    let setpoint = [start[0] + scale * (goal[0] - start[0]), start[1] + scale * (goal[1] - start[1]), goal[2]];
    let r_max = if limit.is_finite() { limit } else { UNLIMITED_YAW_RATE };
    let mut current = toml::Table::new();
    current.insert("speed".into(), speed.into());
    current.insert("direction".into(), grid.current_direction.into());
    let mut set = toml::Table::new();
    set.insert("scenario.setpoint_position".into(), toml::Value::Array(setpoint.iter().map(|&v| v.into()).collect()));
    set.insert("mpc.yaw_rate_max".into(), r_max.into());
    set.insert("disturbance.current".into(), toml::Value::Table(current));
    let limit_text = if limit.is_finite() { format!("|r| ≤ {limit} rad/s") } else { "no yaw-rate limit".to_owned() };
    CellConfig {
        name: format!("d{}-r{}-c{}", short(scale), short(limit), short(speed)),
        about: format!("{scale}× the set-point distance, {limit_text}, a {speed} m/s current"),
        set,
    }
}

/// The longest a grid value may be written in a cell name: three of them, their letters and
/// dashes fit the 24 characters of a name.
pub const MAX_VALUE_NAME: usize = 6;

/// A number in a cell name: `0.05` → `0p05`, `3` → `3`, `0.00001` → `1e-5`, ∞ → `none`
/// (validation refuses a value longer than [`MAX_VALUE_NAME`] either way).
pub fn short(value: f64) -> String {
    if value.is_infinite() {
        return "none".to_owned();
    }
    let plain = format!("{value}");
    let text = if plain.len() <= MAX_VALUE_NAME { plain } else { format!("{value:e}") };
    text.replace('.', "p")
}

/// Where cell `index` of `grid` sits on its axes: (distance, limit, current) indices.
pub fn grid_position(grid: &GridConfig, index: usize) -> (usize, usize, usize) {
    let (limits, currents) = (grid.yaw_rate_max.len().max(1), grid.current_speed.len().max(1));
    (index / (limits * currents), (index / currents) % limits, index % currents)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_is_the_product_of_its_axes_with_the_setpoint_scaled_from_the_start() {
        let mut config = Config::default();
        let grid = GridConfig {
            setpoint_scale: vec![1.0, 3.0],
            yaw_rate_max: vec![f64::INFINITY, 0.05],
            current_speed: vec![0.0, 0.2, 0.5],
            current_direction: 1.5,
        };
        config.experiment.grid = Some(grid.clone());
        let cells = experiment_cells(&config);
        assert_eq!(cells.len(), 12);
        assert_eq!(cells[0].name, "d1-rnone-c0");
        assert_eq!(cells[11].name, "d3-r0p05-c0p5");
        let (start, goal) = (config.scenario.initial_position, config.scenario.setpoint_position);
        let far = cells[11].set["scenario.setpoint_position"].as_array().unwrap();
        assert_eq!(far[0].as_float(), Some(start[0] + 3.0 * (goal[0] - start[0])));
        assert_eq!(far[1].as_float(), Some(start[1] + 3.0 * (goal[1] - start[1])));
        assert_eq!(far[2].as_float(), Some(goal[2]));
        assert_eq!(cells[0].set["mpc.yaw_rate_max"].as_float(), Some(UNLIMITED_YAW_RATE));
        assert_eq!(cells[11].set["disturbance.current"]["speed"].as_float(), Some(0.5));
        for (i, c) in cells.iter().enumerate() {
            let (d, l, s) = grid_position(&grid, i);
            assert_eq!(
                c.name,
                cell(&config, &grid, grid.setpoint_scale[d], grid.yaw_rate_max[l], grid.current_speed[s]).name
            );
            assert_eq!(experiment_cell(&config, i).as_ref(), Some(c), "cell {i} alone");
        }
        assert_eq!(experiment_cell(&config, cells.len()), None);
        assert_eq!(
            (short(0.00001), short(0.05), short(1e300), short(f64::INFINITY)),
            ("1e-5".to_owned(), "0p05".to_owned(), "1e300".to_owned(), "none".to_owned())
        );
    }
}
