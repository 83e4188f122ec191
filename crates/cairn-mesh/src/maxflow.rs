//! Boykov–Kolmogorov max-flow / min-cut ("An experimental comparison of min-cut/max-flow algorithms for
//! energy minimization in vision", PAMI 2004): two search trees, one grown from the source and one from
//! the sink, that are kept between augmentations; orphans left by an augmentation look for a new parent
//! in their own tree (with the paper's timestamp and distance heuristics) before they are freed.
//!
//! The graph is general: nodes carry terminal capacities (source → node and node → sink), edges are
//! added as pairs of opposite arcs with their own capacities. Capacities are `f64` and must be finite
//! and non-negative.

use std::collections::VecDeque;

const NO_ARC: u32 = u32::MAX;
/// `parent` of a node whose parent is a terminal (a tree root).
const TERMINAL: u32 = u32::MAX - 1;
/// `parent` of a node that lost its parent arc and waits for adoption.
const ORPHAN: u32 = u32::MAX - 2;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Tree {
    Free,
    Source,
    Sink,
}

/// A directed graph with a source and a sink for one max-flow computation.
#[derive(Clone, Debug, Default)]
pub struct Graph {
    /// Per node: residual terminal capacity, positive = from the source, negative = to the sink.
    terminal_residual: Vec<f64>,
    first_arc: Vec<u32>,
    parent: Vec<u32>,
    tree: Vec<Tree>,
    timestamp: Vec<u32>,
    distance: Vec<u32>,
    in_active_queue: Vec<bool>,
    /// Per arc (arc `a`'s reverse is `a ^ 1`).
    arc_head: Vec<u32>,
    arc_next: Vec<u32>,
    arc_residual: Vec<f64>,
    /// Flow already pushed through the terminal capacities that were set on both sides of one node.
    flow: f64,
    solved: bool,
}

impl Graph {
    /// An empty graph with room for `nodes` nodes and `edges` edge pairs.
    pub fn with_capacity(nodes: usize, edges: usize) -> Self {
        Graph {
            terminal_residual: Vec::with_capacity(nodes),
            first_arc: Vec::with_capacity(nodes),
            parent: Vec::with_capacity(nodes),
            tree: Vec::with_capacity(nodes),
            timestamp: Vec::with_capacity(nodes),
            distance: Vec::with_capacity(nodes),
            in_active_queue: Vec::with_capacity(nodes),
            arc_head: Vec::with_capacity(2 * edges),
            arc_next: Vec::with_capacity(2 * edges),
            arc_residual: Vec::with_capacity(2 * edges),
            flow: 0.0,
            solved: false,
        }
    }

    /// Adds `count` nodes without terminal capacities; returns the index of the first one.
    pub fn add_nodes(&mut self, count: usize) -> usize {
        let first = self.first_arc.len();
        let total = first + count;
        self.terminal_residual.resize(total, 0.0);
        self.first_arc.resize(total, NO_ARC);
        self.parent.resize(total, NO_ARC);
        self.tree.resize(total, Tree::Free);
        self.timestamp.resize(total, 0);
        self.distance.resize(total, 0);
        self.in_active_queue.resize(total, false);
        first
    }

    pub fn num_nodes(&self) -> usize {
        self.first_arc.len()
    }

    /// Adds `source_capacity` to the arc source → `node` and `sink_capacity` to the arc `node` → sink.
    /// The part common to both is sent straight through (it crosses every cut) and counted in the flow.
    pub fn add_terminal_capacities(
        &mut self,
        node: usize,
        source_capacity: f64,
        sink_capacity: f64,
    ) {
        debug_assert!(source_capacity >= 0.0 && sink_capacity >= 0.0);
        let residual = self.terminal_residual[node];
        let (mut from_source, mut to_sink) = if residual > 0.0 {
            (residual + source_capacity, sink_capacity)
        } else {
            (source_capacity, sink_capacity - residual)
        };
        let through = from_source.min(to_sink);
        self.flow += through;
        from_source -= through;
        to_sink -= through;
        self.terminal_residual[node] = from_source - to_sink;
    }

    /// Adds the arcs `from` → `to` with `capacity` and `to` → `from` with `reverse_capacity`.
    pub fn add_edge(&mut self, from: usize, to: usize, capacity: f64, reverse_capacity: f64) {
        debug_assert!(from != to && capacity >= 0.0 && reverse_capacity >= 0.0);
        let arc = self.arc_head.len() as u32;
        self.arc_head.push(to as u32);
        self.arc_next.push(self.first_arc[from]);
        self.arc_residual.push(capacity);
        self.first_arc[from] = arc;
        self.arc_head.push(from as u32);
        self.arc_next.push(self.first_arc[to]);
        self.arc_residual.push(reverse_capacity);
        self.first_arc[to] = arc + 1;
    }

    /// Whether `node` is on the source side of the minimum cut found by [`Graph::max_flow`]. Nodes that
    /// neither tree reached are on the sink side.
    pub fn is_source_side(&self, node: usize) -> bool {
        self.solved && self.tree[node] == Tree::Source
    }

    /// Computes the maximum flow (= the minimum cut's capacity) from the source to the sink.
    pub fn max_flow(&mut self) -> f64 {
        let n = self.num_nodes();
        let mut active: VecDeque<u32> = VecDeque::new();
        let mut orphans: VecDeque<u32> = VecDeque::new();
        for i in 0..n {
            self.in_active_queue[i] = false;
            self.timestamp[i] = 0;
            let r = self.terminal_residual[i];
            if r > 0.0 {
                self.tree[i] = Tree::Source;
                self.parent[i] = TERMINAL;
                self.distance[i] = 1;
            } else if r < 0.0 {
                self.tree[i] = Tree::Sink;
                self.parent[i] = TERMINAL;
                self.distance[i] = 1;
            } else {
                self.tree[i] = Tree::Free;
                self.parent[i] = NO_ARC;
                continue;
            }
            self.in_active_queue[i] = true;
            active.push_back(i as u32);
        }
        let mut time: u32 = 0;
        while let Some(node) = active.pop_front() {
            let i = node as usize;
            self.in_active_queue[i] = false;
            let tree = self.tree[i];
            if tree == Tree::Free {
                continue;
            }
            // Grow the tree from `i` until a path to the other tree is found.
            let mut middle_arc = NO_ARC;
            let mut arc = self.first_arc[i];
            while arc != NO_ARC {
                let a = arc as usize;
                let j = self.arc_head[a] as usize;
                let residual = if tree == Tree::Source {
                    self.arc_residual[a]
                } else {
                    self.arc_residual[a ^ 1]
                };
                if residual > 0.0 {
                    let tj = self.tree[j];
                    if tj == Tree::Free {
                        self.tree[j] = tree;
                        self.parent[j] = arc ^ 1;
                        self.timestamp[j] = self.timestamp[i];
                        self.distance[j] = self.distance[i] + 1;
                        if !self.in_active_queue[j] {
                            self.in_active_queue[j] = true;
                            active.push_back(j as u32);
                        }
                    } else if tj != tree {
                        middle_arc = if tree == Tree::Source { arc } else { arc ^ 1 };
                        break;
                    } else if self.timestamp[j] <= self.timestamp[i]
                        && self.distance[j] > self.distance[i]
                    {
                        // The paper's heuristic: prefer the shorter path to the terminal.
                        self.parent[j] = arc ^ 1;
                        self.timestamp[j] = self.timestamp[i];
                        self.distance[j] = self.distance[i] + 1;
                    }
                }
                arc = self.arc_next[a];
            }
            if middle_arc == NO_ARC {
                continue;
            }
            // `i` may have more paths: look at it again first.
            self.in_active_queue[i] = true;
            active.push_front(node);
            time += 1;
            self.augment(middle_arc as usize, &mut orphans);
            while let Some(orphan) = orphans.pop_front() {
                self.adopt(orphan as usize, time, &mut orphans, &mut active);
            }
        }
        self.solved = true;
        self.flow
    }

    fn augment(&mut self, middle: usize, orphans: &mut VecDeque<u32>) {
        let s_node = self.arc_head[middle ^ 1] as usize;
        let t_node = self.arc_head[middle] as usize;
        let mut bottleneck = self.arc_residual[middle];
        let mut x = s_node;
        while self.parent[x] != TERMINAL {
            let a = self.parent[x] as usize;
            bottleneck = bottleneck.min(self.arc_residual[a ^ 1]);
            x = self.arc_head[a] as usize;
        }
        bottleneck = bottleneck.min(self.terminal_residual[x]);
        let mut x = t_node;
        while self.parent[x] != TERMINAL {
            let a = self.parent[x] as usize;
            bottleneck = bottleneck.min(self.arc_residual[a]);
            x = self.arc_head[a] as usize;
        }
        bottleneck = bottleneck.min(-self.terminal_residual[x]);

        self.arc_residual[middle] -= bottleneck;
        self.arc_residual[middle ^ 1] += bottleneck;
        let mut x = s_node;
        while self.parent[x] != TERMINAL {
            let a = self.parent[x] as usize;
            self.arc_residual[a] += bottleneck;
            self.arc_residual[a ^ 1] -= bottleneck;
            let next = self.arc_head[a] as usize;
            if self.arc_residual[a ^ 1] <= 0.0 {
                self.arc_residual[a ^ 1] = 0.0;
                self.parent[x] = ORPHAN;
                orphans.push_back(x as u32);
            }
            x = next;
        }
        self.terminal_residual[x] -= bottleneck;
        if self.terminal_residual[x] <= 0.0 {
            self.terminal_residual[x] = 0.0;
            self.parent[x] = ORPHAN;
            orphans.push_back(x as u32);
        }
        let mut x = t_node;
        while self.parent[x] != TERMINAL {
            let a = self.parent[x] as usize;
            self.arc_residual[a ^ 1] += bottleneck;
            self.arc_residual[a] -= bottleneck;
            let next = self.arc_head[a] as usize;
            if self.arc_residual[a] <= 0.0 {
                self.arc_residual[a] = 0.0;
                self.parent[x] = ORPHAN;
                orphans.push_back(x as u32);
            }
            x = next;
        }
        self.terminal_residual[x] += bottleneck;
        if self.terminal_residual[x] >= 0.0 {
            self.terminal_residual[x] = 0.0;
            self.parent[x] = ORPHAN;
            orphans.push_back(x as u32);
        }
        self.flow += bottleneck;
    }

    /// Finds `x` a new parent in its tree, or frees it and orphans its children.
    fn adopt(
        &mut self,
        x: usize,
        time: u32,
        orphans: &mut VecDeque<u32>,
        active: &mut VecDeque<u32>,
    ) {
        let tree = self.tree[x];
        let mut best_arc = NO_ARC;
        let mut best_distance = u32::MAX;
        let mut arc = self.first_arc[x];
        while arc != NO_ARC {
            let a = arc as usize;
            let j = self.arc_head[a] as usize;
            // The arc that would carry flow from the new parent `j` to `x` (source tree) or from `x`
            // to `j` (sink tree).
            let residual = if tree == Tree::Source {
                self.arc_residual[a ^ 1]
            } else {
                self.arc_residual[a]
            };
            if self.tree[j] == tree && residual > 0.0 {
                // Is `j` still rooted at the terminal? Walk up, stopping at a node checked at this time.
                let mut k = j;
                let mut d: u32 = 0;
                let rooted = loop {
                    if self.timestamp[k] == time {
                        d = d.saturating_add(self.distance[k]);
                        break true;
                    }
                    let p = self.parent[k];
                    d += 1;
                    if p == TERMINAL {
                        self.timestamp[k] = time;
                        self.distance[k] = 1;
                        break true;
                    }
                    if p == ORPHAN || p == NO_ARC {
                        break false;
                    }
                    k = self.arc_head[p as usize] as usize;
                };
                if rooted {
                    if d < best_distance {
                        best_distance = d;
                        best_arc = arc;
                    }
                    // Record the distances along the checked path for the next orphans.
                    let mut k = j;
                    while self.timestamp[k] != time {
                        self.timestamp[k] = time;
                        self.distance[k] = d;
                        d = d.saturating_sub(1);
                        k = self.arc_head[self.parent[k] as usize] as usize;
                    }
                }
            }
            arc = self.arc_next[a];
        }
        if best_arc != NO_ARC {
            self.parent[x] = best_arc;
            self.timestamp[x] = time;
            self.distance[x] = best_distance.saturating_add(1);
            return;
        }
        // No parent: `x` becomes free; its neighbours in the tree may reach it again later.
        let mut arc = self.first_arc[x];
        while arc != NO_ARC {
            let a = arc as usize;
            let j = self.arc_head[a] as usize;
            if self.tree[j] == tree {
                let residual = if tree == Tree::Source {
                    self.arc_residual[a ^ 1]
                } else {
                    self.arc_residual[a]
                };
                if residual > 0.0 && !self.in_active_queue[j] {
                    self.in_active_queue[j] = true;
                    active.push_back(j as u32);
                }
                let p = self.parent[j];
                if p != TERMINAL
                    && p != ORPHAN
                    && p != NO_ARC
                    && self.arc_head[p as usize] as usize == x
                {
                    self.parent[j] = ORPHAN;
                    orphans.push_back(j as u32);
                }
            }
            arc = self.arc_next[a];
        }
        self.tree[x] = Tree::Free;
        self.parent[x] = NO_ARC;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct SplitMix(u64);
    impl SplitMix {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
    }

    /// Min-cut capacity by trying every partition; `source_side` bit i = node i with the source.
    fn cut_value(
        source_side: &dyn Fn(usize) -> bool,
        terminals: &[(f64, f64)],
        edges: &[(usize, usize, f64, f64)],
    ) -> f64 {
        let mut value = 0.0;
        for (i, &(from_source, to_sink)) in terminals.iter().enumerate() {
            value += if source_side(i) { to_sink } else { from_source };
        }
        for &(a, b, c, rc) in edges {
            if source_side(a) && !source_side(b) {
                value += c;
            }
            if source_side(b) && !source_side(a) {
                value += rc;
            }
        }
        value
    }

    #[test]
    fn max_flow_equals_brute_force_min_cut_on_random_graphs() {
        let mut rng = SplitMix(7);
        for trial in 0..400 {
            let n = 2 + rng.below(9) as usize;
            let integer = trial % 2 == 0;
            let cap = |rng: &mut SplitMix| {
                if rng.below(3) == 0 {
                    0.0
                } else if integer {
                    rng.below(10) as f64
                } else {
                    rng.below(1 << 20) as f64 / (1 << 16) as f64
                }
            };
            let terminals: Vec<(f64, f64)> =
                (0..n).map(|_| (cap(&mut rng), cap(&mut rng))).collect();
            let num_edges = rng.below(3 * n as u64) as usize;
            let mut edges = Vec::new();
            for _ in 0..num_edges {
                let a = rng.below(n as u64) as usize;
                let b = rng.below(n as u64) as usize;
                if a != b {
                    edges.push((a, b, cap(&mut rng), cap(&mut rng)));
                }
            }
            let mut graph = Graph::with_capacity(n, edges.len());
            graph.add_nodes(n);
            for (i, &(s, t)) in terminals.iter().enumerate() {
                graph.add_terminal_capacities(i, s, t);
            }
            for &(a, b, c, rc) in &edges {
                graph.add_edge(a, b, c, rc);
            }
            let flow = graph.max_flow();
            let mut best = f64::INFINITY;
            for mask in 0u32..(1 << n) {
                let value = cut_value(&|i| mask & (1 << i) != 0, &terminals, &edges);
                best = best.min(value);
            }
            let tolerance = 1e-9 * (1.0 + best);
            assert!(
                (flow - best).abs() <= tolerance,
                "trial {trial}: flow {flow}, brute-force min cut {best}"
            );
            let found = cut_value(&|i| graph.is_source_side(i), &terminals, &edges);
            assert!(
                (found - best).abs() <= tolerance,
                "trial {trial}: the reported cut costs {found}, the min cut {best}"
            );
        }
    }

    #[test]
    fn a_chain_is_cut_at_its_weakest_edge() {
        let mut graph = Graph::with_capacity(5, 4);
        graph.add_nodes(5);
        graph.add_terminal_capacities(0, 10.0, 0.0);
        graph.add_terminal_capacities(4, 0.0, 10.0);
        for (i, c) in [4.0, 3.0, 0.5, 2.0].into_iter().enumerate() {
            graph.add_edge(i, i + 1, c, 0.0);
        }
        assert_eq!(graph.max_flow(), 0.5);
        let sides: Vec<bool> = (0..5).map(|i| graph.is_source_side(i)).collect();
        assert_eq!(sides, [true, true, true, false, false]);
    }
}
