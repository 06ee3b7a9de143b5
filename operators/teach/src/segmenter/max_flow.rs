//! Minimum s-t cut by the Boykov-Kolmogorov max-flow algorithm ("An experimental comparison of
//! min-cut/max-flow algorithms for energy minimization in vision", TPAMI 2004): two search trees
//! grown from the terminals and reused after each augmentation. Much faster than Dinic on the
//! grid-like graphs of vision (the pixel band around a boundary).

use std::collections::VecDeque;

/// A flow network with a source and a sink; inner nodes are `0..n`.
pub struct FlowGraph {
    /// Residual terminal capacity: > 0 from the source to the node, < 0 from the node to the sink.
    terminal: Vec<f64>,
    first: Vec<usize>,
    next: Vec<usize>,
    head: Vec<usize>,
    cap: Vec<f64>,
}

const NONE: usize = usize::MAX;
/// Parent marker of a node attached directly to its terminal.
const TERMINAL: usize = usize::MAX - 1;
/// Parent marker of an orphan waiting for adoption.
const ORPHAN: usize = usize::MAX - 2;
const EPS: f64 = 1e-9;

#[derive(Clone, Copy, PartialEq, Eq)]
enum Tree {
    Free,
    Source,
    Sink,
}

impl FlowGraph {
    pub fn new(nodes: usize) -> Self {
        Self {
            terminal: vec![0.0; nodes],
            first: vec![NONE; nodes],
            next: Vec::new(),
            head: Vec::new(),
            cap: Vec::new(),
        }
    }

    /// Terminal weights of `node`: `to_source` is paid when the node ends on the sink side,
    /// `to_sink` when it ends on the source side. Adds to earlier weights.
    pub fn add_terminal(&mut self, node: usize, to_source: f64, to_sink: f64) {
        self.terminal[node] += to_source.max(0.0) - to_sink.max(0.0);
    }

    /// `ab` is paid when `a` is on the source side and `b` on the sink side, `ba` the reverse.
    pub fn add_edge(&mut self, a: usize, b: usize, ab: f64, ba: f64) {
        for (from, to, c) in [(a, b, ab), (b, a, ba)] {
            self.next.push(self.first[from]);
            self.head.push(to);
            self.cap.push(c.max(0.0));
            self.first[from] = self.head.len() - 1;
        }
    }

    /// Runs max-flow; returns, for every node, whether it is on the source side of a minimum cut.
    pub fn min_cut(mut self) -> Vec<bool> {
        let n = self.terminal.len();
        let mut tree = vec![Tree::Free; n];
        let mut parent = vec![NONE; n];
        let mut active = VecDeque::new();
        let mut is_active = vec![false; n];
        for i in 0..n {
            if self.terminal[i] > EPS {
                tree[i] = Tree::Source;
                parent[i] = TERMINAL;
            } else if self.terminal[i] < -EPS {
                tree[i] = Tree::Sink;
                parent[i] = TERMINAL;
            } else {
                continue;
            }
            active.push_back(i);
            is_active[i] = true;
        }
        let mut orphans: Vec<usize> = Vec::new();
        let mut current: Option<usize> = None;
        loop {
            let i = match current.take().filter(|&i| tree[i] != Tree::Free) {
                Some(i) => i,
                None => {
                    let mut found = None;
                    while let Some(i) = active.pop_front() {
                        is_active[i] = false;
                        if tree[i] != Tree::Free {
                            found = Some(i);
                            break;
                        }
                    }
                    match found {
                        Some(i) => i,
                        None => break,
                    }
                }
            };
            // Growth: look for an arc joining the two trees; `middle` goes source side -> sink side.
            let mut middle = NONE;
            let mut a = self.first[i];
            while a != NONE {
                let j = self.head[a];
                if tree[i] == Tree::Source {
                    if self.cap[a] > EPS {
                        match tree[j] {
                            Tree::Free => {
                                tree[j] = Tree::Source;
                                parent[j] = a ^ 1;
                                if !is_active[j] {
                                    is_active[j] = true;
                                    active.push_back(j);
                                }
                            }
                            Tree::Sink => {
                                middle = a;
                                break;
                            }
                            Tree::Source => {}
                        }
                    }
                } else if self.cap[a ^ 1] > EPS {
                    match tree[j] {
                        Tree::Free => {
                            tree[j] = Tree::Sink;
                            parent[j] = a ^ 1;
                            if !is_active[j] {
                                is_active[j] = true;
                                active.push_back(j);
                            }
                        }
                        Tree::Source => {
                            middle = a ^ 1;
                            break;
                        }
                        Tree::Sink => {}
                    }
                }
                a = self.next[a];
            }
            if middle == NONE {
                continue;
            }
            current = Some(i);
            self.augment(middle, &mut parent, &mut orphans);
            self.adopt(
                &mut orphans,
                &mut tree,
                &mut parent,
                &mut active,
                &mut is_active,
            );
        }
        tree.iter().map(|&t| t == Tree::Source).collect()
    }

    fn augment(&mut self, middle: usize, parent: &mut [usize], orphans: &mut Vec<usize>) {
        let tail = self.head[middle ^ 1];
        let tip = self.head[middle];
        let mut bottleneck = self.cap[middle];
        let mut i = tail;
        loop {
            let p = parent[i];
            if p == TERMINAL {
                bottleneck = bottleneck.min(self.terminal[i]);
                break;
            }
            bottleneck = bottleneck.min(self.cap[p ^ 1]);
            i = self.head[p];
        }
        let mut i = tip;
        loop {
            let p = parent[i];
            if p == TERMINAL {
                bottleneck = bottleneck.min(-self.terminal[i]);
                break;
            }
            bottleneck = bottleneck.min(self.cap[p]);
            i = self.head[p];
        }
        self.cap[middle] -= bottleneck;
        self.cap[middle ^ 1] += bottleneck;
        let mut i = tail;
        loop {
            let p = parent[i];
            if p == TERMINAL {
                self.terminal[i] -= bottleneck;
                if self.terminal[i] <= EPS {
                    parent[i] = ORPHAN;
                    orphans.push(i);
                }
                break;
            }
            self.cap[p] += bottleneck;
            self.cap[p ^ 1] -= bottleneck;
            let up = self.head[p];
            if self.cap[p ^ 1] <= EPS {
                parent[i] = ORPHAN;
                orphans.push(i);
            }
            i = up;
        }
        let mut i = tip;
        loop {
            let p = parent[i];
            if p == TERMINAL {
                self.terminal[i] += bottleneck;
                if self.terminal[i] >= -EPS {
                    parent[i] = ORPHAN;
                    orphans.push(i);
                }
                break;
            }
            self.cap[p ^ 1] += bottleneck;
            self.cap[p] -= bottleneck;
            let up = self.head[p];
            if self.cap[p] <= EPS {
                parent[i] = ORPHAN;
                orphans.push(i);
            }
            i = up;
        }
    }

    /// Whether `j`'s path of parents still reaches its terminal.
    fn rooted(&self, mut j: usize, parent: &[usize]) -> bool {
        loop {
            match parent[j] {
                TERMINAL => return true,
                ORPHAN | NONE => return false,
                p => j = self.head[p],
            }
        }
    }

    fn adopt(
        &mut self,
        orphans: &mut Vec<usize>,
        tree: &mut [Tree],
        parent: &mut [usize],
        active: &mut VecDeque<usize>,
        is_active: &mut [bool],
    ) {
        while let Some(i) = orphans.pop() {
            let side = tree[i];
            let mut a = self.first[i];
            let mut adopted = false;
            while a != NONE {
                let j = self.head[a];
                // Source tree: flow comes j -> i, so the arc j -> i (a ^ 1) needs residual;
                // sink tree: flow goes i -> j along a.
                let residual = if side == Tree::Source {
                    self.cap[a ^ 1]
                } else {
                    self.cap[a]
                };
                if tree[j] == side && residual > EPS && self.rooted(j, parent) {
                    parent[i] = a;
                    adopted = true;
                    break;
                }
                a = self.next[a];
            }
            if adopted {
                continue;
            }
            tree[i] = Tree::Free;
            parent[i] = NONE;
            let mut a = self.first[i];
            while a != NONE {
                let j = self.head[a];
                if tree[j] == side {
                    let residual = if side == Tree::Source {
                        self.cap[a ^ 1]
                    } else {
                        self.cap[a]
                    };
                    if residual > EPS && !is_active[j] {
                        is_active[j] = true;
                        active.push_back(j);
                    }
                    let pj = parent[j];
                    if pj != TERMINAL && pj != ORPHAN && pj != NONE && self.head[pj] == i {
                        parent[j] = ORPHAN;
                        orphans.push(j);
                    }
                }
                a = self.next[a];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuts_the_cheap_edge() {
        let mut g = FlowGraph::new(2);
        g.add_terminal(0, 5.0, 0.0);
        g.add_terminal(1, 0.0, 5.0);
        g.add_edge(0, 1, 1.0, 1.0);
        assert_eq!(g.min_cut(), vec![true, false]);
        let mut g = FlowGraph::new(2);
        g.add_terminal(0, 5.0, 0.0);
        g.add_terminal(1, 0.0, 2.0);
        g.add_edge(0, 1, 10.0, 10.0);
        assert_eq!(g.min_cut(), vec![true, true]);
    }

    /// The cut's energy equals the brute-force minimum over all labelings of random graphs.
    #[test]
    fn matches_brute_force_on_random_graphs() {
        let mut state = 99u64;
        let mut rand = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 33) % 1000) as f64 / 100.0
        };
        for _ in 0..200 {
            let n = 7;
            let terms: Vec<(f64, f64)> = (0..n).map(|_| (rand(), rand())).collect();
            let mut edges = Vec::new();
            for a in 0..n {
                for b in a + 1..n {
                    if rand() < 4.0 {
                        edges.push((a, b, rand(), rand()));
                    }
                }
            }
            let energy = |side: &dyn Fn(usize) -> bool| -> f64 {
                let mut e = 0.0;
                for (i, &(s, t)) in terms.iter().enumerate() {
                    e += if side(i) { t } else { s };
                }
                for &(a, b, ab, ba) in &edges {
                    if side(a) && !side(b) {
                        e += ab;
                    }
                    if side(b) && !side(a) {
                        e += ba;
                    }
                }
                e
            };
            let mut g = FlowGraph::new(n);
            for (i, &(s, t)) in terms.iter().enumerate() {
                g.add_terminal(i, s, t);
            }
            for &(a, b, ab, ba) in &edges {
                g.add_edge(a, b, ab, ba);
            }
            let cut = g.min_cut();
            let got = energy(&|i| cut[i]);
            let best = (0..1u32 << n)
                .map(|m| energy(&|i| m >> i & 1 == 1))
                .fold(f64::INFINITY, f64::min);
            assert!(
                (got - best).abs() < 1e-6,
                "cut energy {got}, minimum {best}"
            );
        }
    }
}
