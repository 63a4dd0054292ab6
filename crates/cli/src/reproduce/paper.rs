//! The paper's numbers (Tables I–III: mean reward per step), as data, for the report to
//! print beside ours.

/// One published cell: table, policy row, world and route (`None`: any), the number.
struct Cell {
    table: &'static str,
    policy: &'static str,
    world: Option<&'static str>,
    route: Option<&'static str>,
    value: f64,
}

const fn cell(table: &'static str, policy: &'static str, world: Option<&'static str>, route: Option<&'static str>, value: f64) -> Cell {
    Cell { table, policy, world, route, value }
}

/// Table I gives one number per block world; Table II one per bigmap route; Table III one
/// per policy on the neighborhood's test route.
const PAPER: &[Cell] = &[
    cell("table1", "random", Some("blockworld-train"), None, -0.0061),
    cell("table1", "random", Some("blockworld-test1"), None, 0.0616),
    cell("table1", "random", Some("blockworld-test2"), None, 0.0308),
    cell("table1", "trained", Some("blockworld-train"), None, 0.3444),
    cell("table1", "trained", Some("blockworld-test1"), None, 0.3581),
    cell("table1", "trained", Some("blockworld-test2"), None, 0.3662),
    cell("table2", "random", None, Some("mountain"), 0.2654),
    cell("table2", "random", None, Some("block"), 0.1203),
    cell("table2", "random", None, Some("pillar"), 0.2319),
    cell("table2", "random", None, Some("long"), 0.1944),
    cell("table2", "trained", None, Some("mountain"), 0.5908),
    cell("table2", "trained", None, Some("block"), 0.3957),
    cell("table2", "trained", None, Some("pillar"), 0.4687),
    cell("table2", "trained", None, Some("long"), 0.5052),
    cell("table3", "random", None, None, 0.2047),
    cell("table3", "bigmap/long", None, None, 0.5760),
    cell("table3", "bigmap/block", None, None, 0.4638),
    cell("table3", "neighborhood/train", None, None, 0.5882),
    cell("table3", "neighborhood/roam", None, None, 0.5546),
];

/// The paper's number for a cell, if it published one.
pub fn paper(table: &str, policy: &str, world: &str, route: &str) -> Option<f64> {
    PAPER.iter().find(|c| c.table == table && c.policy == policy && c.world.is_none_or(|w| w == world) && c.route.is_none_or(|r| r == route)).map(|c| c.value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_found_by_table_policy_world_and_route() {
        assert_eq!(paper("table1", "trained", "blockworld-test1", "path"), Some(0.3581));
        assert_eq!(paper("table2", "random", "bigmap", "pillar"), Some(0.2319));
        assert_eq!(paper("table3", "neighborhood/roam", "neighborhood", "test"), Some(0.5546));
        assert_eq!(paper("table1", "back", "blockworld-test1", "path"), None);
        assert_eq!(paper("table2", "trained", "bigmap", "roam"), None);
    }
}
