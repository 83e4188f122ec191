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
/// One node's state, kept together because the search reads all of it at once.
#[derive(Clone, Copy, Debug)]
struct Node {
    /// Residual terminal capacity: positive = from the source, negative = to the sink.
    terminal_residual: f64,
    first_arc: u32,
    parent: u32,
    timestamp: u32,
    distance: u32,
    tree: Tree,
    in_active_queue: bool,
}

#[derive(Clone, Copy, Debug)]
struct Arc {
    head: u32,
    next: u32,
    residual: f64,
}

#[derive(Clone, Debug, Default)]
pub struct Graph {
    nodes: Vec<Node>,
    /// Arc `a`'s reverse is `a ^ 1` (the pair shares a cache line).
    arcs: Vec<Arc>,
    /// Flow already pushed through the terminal capacities that were set on both sides of one node.
    flow: f64,
    solved: bool,
}

impl Graph {
    /// An empty graph with room for `nodes` nodes and `edges` edge pairs.
    pub fn with_capacity(nodes: usize, edges: usize) -> Self {
        Graph {
            nodes: Vec::with_capacity(nodes),
            arcs: Vec::with_capacity(2 * edges),
            flow: 0.0,
            solved: false,
        }
    }

    /// Adds `count` nodes without terminal capacities; returns the index of the first one.
    pub fn add_nodes(&mut self, count: usize) -> usize {
        let first = self.nodes.len();
        self.nodes.resize(
            first + count,
            Node {
                terminal_residual: 0.0,
                first_arc: NO_ARC,
                parent: NO_ARC,
                timestamp: 0,
                distance: 0,
                tree: Tree::Free,
                in_active_queue: false,
            },
        );
        first
    }

    pub fn num_nodes(&self) -> usize {
        self.nodes.len()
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
        let residual = self.nodes[node].terminal_residual;
        let (mut from_source, mut to_sink) = if residual > 0.0 {
            (residual + source_capacity, sink_capacity)
        } else {
            (source_capacity, sink_capacity - residual)
        };
        let through = from_source.min(to_sink);
        self.flow += through;
        from_source -= through;
        to_sink -= through;
        self.nodes[node].terminal_residual = from_source - to_sink;
    }

    /// Adds the arcs `from` → `to` with `capacity` and `to` → `from` with `reverse_capacity`.
    pub fn add_edge(&mut self, from: usize, to: usize, capacity: f64, reverse_capacity: f64) {
        debug_assert!(from != to && capacity >= 0.0 && reverse_capacity >= 0.0);
        let arc = self.arcs.len() as u32;
        self.arcs.push(Arc {
            head: to as u32,
            next: self.nodes[from].first_arc,
            residual: capacity,
        });
        self.nodes[from].first_arc = arc;
        self.arcs.push(Arc {
            head: from as u32,
            next: self.nodes[to].first_arc,
            residual: reverse_capacity,
        });
        self.nodes[to].first_arc = arc + 1;
    }

    /// Whether `node` is on the source side of the minimum cut found by [`Graph::max_flow`]. Nodes that
    /// neither tree reached are on the sink side.
    pub fn is_source_side(&self, node: usize) -> bool {
        self.solved && self.nodes[node].tree == Tree::Source
    }

    /// Computes the maximum flow (= the minimum cut's capacity) from the source to the sink.
    pub fn max_flow(&mut self) -> f64 {
        let n = self.num_nodes();
        let mut active: VecDeque<u32> = VecDeque::new();
        let mut orphans: VecDeque<u32> = VecDeque::new();
        for i in 0..n {
            self.nodes[i].in_active_queue = false;
            self.nodes[i].timestamp = 0;
            let r = self.nodes[i].terminal_residual;
            if r > 0.0 {
                self.nodes[i].tree = Tree::Source;
                self.nodes[i].parent = TERMINAL;
                self.nodes[i].distance = 1;
            } else if r < 0.0 {
                self.nodes[i].tree = Tree::Sink;
                self.nodes[i].parent = TERMINAL;
                self.nodes[i].distance = 1;
            } else {
                self.nodes[i].tree = Tree::Free;
                self.nodes[i].parent = NO_ARC;
                continue;
            }
            self.nodes[i].in_active_queue = true;
            active.push_back(i as u32);
        }
        let mut time: u32 = 0;
        while let Some(node) = active.pop_front() {
            let i = node as usize;
            self.nodes[i].in_active_queue = false;
            let tree = self.nodes[i].tree;
            if tree == Tree::Free {
                continue;
            }
            // Grow the tree from `i` until a path to the other tree is found.
            let mut middle_arc = NO_ARC;
            let mut arc = self.nodes[i].first_arc;
            while arc != NO_ARC {
                let a = arc as usize;
                let j = self.arcs[a].head as usize;
                let residual = if tree == Tree::Source {
                    self.arcs[a].residual
                } else {
                    self.arcs[a ^ 1].residual
                };
                if residual > 0.0 {
                    let tj = self.nodes[j].tree;
                    if tj == Tree::Free {
                        self.nodes[j].tree = tree;
                        self.nodes[j].parent = arc ^ 1;
                        self.nodes[j].timestamp = self.nodes[i].timestamp;
                        self.nodes[j].distance = self.nodes[i].distance + 1;
                        if !self.nodes[j].in_active_queue {
                            self.nodes[j].in_active_queue = true;
                            active.push_back(j as u32);
                        }
                    } else if tj != tree {
                        middle_arc = if tree == Tree::Source { arc } else { arc ^ 1 };
                        break;
                    } else if self.nodes[j].timestamp <= self.nodes[i].timestamp
                        && self.nodes[j].distance > self.nodes[i].distance
                    {
                        // The paper's heuristic: prefer the shorter path to the terminal.
                        self.nodes[j].parent = arc ^ 1;
                        self.nodes[j].timestamp = self.nodes[i].timestamp;
                        self.nodes[j].distance = self.nodes[i].distance + 1;
                    }
                }
                arc = self.arcs[a].next;
            }
            if middle_arc == NO_ARC {
                continue;
            }
            // `i` may have more paths: look at it again first.
            self.nodes[i].in_active_queue = true;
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
        let s_node = self.arcs[middle ^ 1].head as usize;
        let t_node = self.arcs[middle].head as usize;
        let mut bottleneck = self.arcs[middle].residual;
        let mut x = s_node;
        while self.nodes[x].parent != TERMINAL {
            let a = self.nodes[x].parent as usize;
            bottleneck = bottleneck.min(self.arcs[a ^ 1].residual);
            x = self.arcs[a].head as usize;
        }
        bottleneck = bottleneck.min(self.nodes[x].terminal_residual);
        let mut x = t_node;
        while self.nodes[x].parent != TERMINAL {
            let a = self.nodes[x].parent as usize;
            bottleneck = bottleneck.min(self.arcs[a].residual);
            x = self.arcs[a].head as usize;
        }
        bottleneck = bottleneck.min(-self.nodes[x].terminal_residual);

        self.arcs[middle].residual -= bottleneck;
        self.arcs[middle ^ 1].residual += bottleneck;
        let mut x = s_node;
        while self.nodes[x].parent != TERMINAL {
            let a = self.nodes[x].parent as usize;
            self.arcs[a].residual += bottleneck;
            self.arcs[a ^ 1].residual -= bottleneck;
            let next = self.arcs[a].head as usize;
            if self.arcs[a ^ 1].residual <= 0.0 {
                self.arcs[a ^ 1].residual = 0.0;
                self.nodes[x].parent = ORPHAN;
                orphans.push_back(x as u32);
            }
            x = next;
        }
        self.nodes[x].terminal_residual -= bottleneck;
        if self.nodes[x].terminal_residual <= 0.0 {
            self.nodes[x].terminal_residual = 0.0;
            self.nodes[x].parent = ORPHAN;
            orphans.push_back(x as u32);
        }
        let mut x = t_node;
        while self.nodes[x].parent != TERMINAL {
            let a = self.nodes[x].parent as usize;
            self.arcs[a ^ 1].residual += bottleneck;
            self.arcs[a].residual -= bottleneck;
            let next = self.arcs[a].head as usize;
            if self.arcs[a].residual <= 0.0 {
                self.arcs[a].residual = 0.0;
                self.nodes[x].parent = ORPHAN;
                orphans.push_back(x as u32);
            }
            x = next;
        }
        self.nodes[x].terminal_residual += bottleneck;
        if self.nodes[x].terminal_residual >= 0.0 {
            self.nodes[x].terminal_residual = 0.0;
            self.nodes[x].parent = ORPHAN;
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
        let tree = self.nodes[x].tree;
        let mut best_arc = NO_ARC;
        let mut best_distance = u32::MAX;
        let mut arc = self.nodes[x].first_arc;
        while arc != NO_ARC {
            let a = arc as usize;
            let j = self.arcs[a].head as usize;
            // The arc that would carry flow from the new parent `j` to `x` (source tree) or from `x`
            // to `j` (sink tree).
            let residual = if tree == Tree::Source {
                self.arcs[a ^ 1].residual
            } else {
                self.arcs[a].residual
            };
            if self.nodes[j].tree == tree && residual > 0.0 {
                // Is `j` still rooted at the terminal? Walk up, stopping at a node checked at this time.
                let mut k = j;
                let mut d: u32 = 0;
                let rooted = loop {
                    if self.nodes[k].timestamp == time {
                        d = d.saturating_add(self.nodes[k].distance);
                        break true;
                    }
                    let p = self.nodes[k].parent;
                    d += 1;
                    if p == TERMINAL {
                        self.nodes[k].timestamp = time;
                        self.nodes[k].distance = 1;
                        break true;
                    }
                    if p == ORPHAN || p == NO_ARC {
                        break false;
                    }
                    k = self.arcs[p as usize].head as usize;
                };
                if rooted {
                    if d < best_distance {
                        best_distance = d;
                        best_arc = arc;
                    }
                    // Record the distances along the checked path for the next orphans.
                    let mut k = j;
                    while self.nodes[k].timestamp != time {
                        self.nodes[k].timestamp = time;
                        self.nodes[k].distance = d;
                        d = d.saturating_sub(1);
                        k = self.arcs[self.nodes[k].parent as usize].head as usize;
                    }
                }
            }
            arc = self.arcs[a].next;
        }
        if best_arc != NO_ARC {
            self.nodes[x].parent = best_arc;
            self.nodes[x].timestamp = time;
            self.nodes[x].distance = best_distance.saturating_add(1);
            return;
        }
        // No parent: `x` becomes free; its neighbours in the tree may reach it again later.
        let mut arc = self.nodes[x].first_arc;
        while arc != NO_ARC {
            let a = arc as usize;
            let j = self.arcs[a].head as usize;
            if self.nodes[j].tree == tree {
                let residual = if tree == Tree::Source {
                    self.arcs[a ^ 1].residual
                } else {
                    self.arcs[a].residual
                };
                if residual > 0.0 && !self.nodes[j].in_active_queue {
                    self.nodes[j].in_active_queue = true;
                    active.push_back(j as u32);
                }
                let p = self.nodes[j].parent;
                if p != TERMINAL
                    && p != ORPHAN
                    && p != NO_ARC
                    && self.arcs[p as usize].head as usize == x
                {
                    self.nodes[j].parent = ORPHAN;
                    orphans.push_back(j as u32);
                }
            }
            arc = self.arcs[a].next;
        }
        self.nodes[x].tree = Tree::Free;
        self.nodes[x].parent = NO_ARC;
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
