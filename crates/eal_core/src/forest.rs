//! A histogram random-forest regressor: the Adaptive agent's surrogate of the score.
//!
//! The hyper-parameters mean what scikit-learn's `RandomForestRegressor` means by them, with
//! its defaults: 100 fully grown trees, squared error, every feature tried at every split
//! (`max_features = None`), `min_samples_split = 2`, `min_samples_leaf = 1`, and a bootstrap
//! sample of `n` draws per tree. Two things differ, both on purpose:
//!
//! - Split thresholds are searched over at most `max_bins` bins per feature. A feature with at
//!   most `max_bins` distinct training values (every lattice feature: rows, columns, headings,
//!   pitches) gets one bin per value, so the search is then exact, with thresholds halfway
//!   between consecutive values as scikit-learn places them.
//! - [`Forest::predict_grid`] evaluates the forest over a whole product grid (the lattice)
//!   without visiting states one by one: each tree is descended once per 64 combinations of
//!   the small axes, keeping a rectangle of the large ones, and each leaf updates the boxes of
//!   states it owns (see `GridEvaluator`).
//!
//! Every tree draws from its own SplitMix64 stream, derived from the seed and the tree's index,
//! so a seed gives the same forest on any number of threads.

use rayon::prelude::*;

use crate::error::{EalError, Result};
use crate::rng::SplitMix64;

/// The forest's hyper-parameters (scikit-learn's names and defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct ForestParams {
    /// Trees (`n_estimators`), at least 1.
    pub n_trees: usize,
    /// Features tried per split; `None` tries all (scikit-learn's regressor default).
    pub max_features: Option<usize>,
    /// A node with fewer samples is a leaf; at least 2.
    pub min_samples_split: usize,
    /// Each child keeps at least this many samples; at least 1.
    pub min_samples_leaf: usize,
    /// `None` grows trees until their leaves are pure or too small.
    pub max_depth: Option<usize>,
    /// Each tree sees `n` draws with replacement (else every sample once).
    pub bootstrap: bool,
    /// Bins per feature, in `2..=65536`.
    pub max_bins: usize,
    /// Seeds the bootstrap and the feature order; `None` draws one.
    pub seed: Option<u64>,
    /// Threads that grow trees: 1 is sequential, 0 is rayon's default.
    pub threads: usize,
}

impl Default for ForestParams {
    fn default() -> Self {
        ForestParams {
            n_trees: 100,
            max_features: None,
            min_samples_split: 2,
            min_samples_leaf: 1,
            max_depth: None,
            bootstrap: true,
            max_bins: 256,
            seed: None,
            threads: 1,
        }
    }
}

/// The most trees one forest may have: far above any use (scikit-learn's default is 100),
/// low enough that a typo is an error instead of an allocation that aborts the process.
pub const MAX_TREES: usize = 100_000;
/// The most threads one fit may start.
pub const MAX_THREADS: usize = 1024;
/// The most points `predict_grid` evaluates in one call (its two outputs: 2 GiB of `f64`).
pub const MAX_GRID_POINTS: usize = 1 << 27;

impl ForestParams {
    fn validate(&self, n_features: usize) -> Result<()> {
        if self.n_trees == 0 || self.n_trees > MAX_TREES {
            return Err(EalError::invalid(
                "n_trees",
                format!("must be in 1..={MAX_TREES}, got {}", self.n_trees),
            ));
        }
        if self.threads > MAX_THREADS {
            return Err(EalError::invalid(
                "threads",
                format!(
                    "must be in 0..={MAX_THREADS} (0: rayon's default), got {}",
                    self.threads
                ),
            ));
        }
        if let Some(m) = self.max_features {
            if m == 0 || m > n_features {
                return Err(EalError::invalid(
                    "max_features",
                    format!("must be in 1..={n_features} (the number of features), got {m}"),
                ));
            }
        }
        if self.min_samples_split < 2 {
            return Err(EalError::invalid(
                "min_samples_split",
                format!("must be at least 2, got {}", self.min_samples_split),
            ));
        }
        if self.min_samples_leaf == 0 {
            return Err(EalError::invalid(
                "min_samples_leaf",
                "must be at least 1, got 0",
            ));
        }
        if !(2..=65536).contains(&self.max_bins) {
            return Err(EalError::invalid(
                "max_bins",
                format!("must be in 2..=65536, got {}", self.max_bins),
            ));
        }
        Ok(())
    }
}

/// One node, 16 bytes so that a tree stays in cache: a split (samples with
/// `x[feature] <= value` go to `left`, the others to `left + 1`) or a leaf
/// (`feature == LEAF`, `value` its prediction).
#[derive(Debug, Clone, Copy)]
struct Node {
    feature: u32,
    left: u32,
    value: f64,
}

impl Node {
    fn right(&self) -> u32 {
        self.left + 1
    }
}

const LEAF: u32 = u32::MAX;

#[derive(Debug, Clone)]
struct Tree {
    nodes: Vec<Node>,
}

impl Tree {
    fn predict(&self, x: &[f64]) -> f64 {
        let mut at = 0usize;
        loop {
            let node = &self.nodes[at];
            if node.feature == LEAF {
                return node.value;
            }
            at = if x[node.feature as usize] <= node.value {
                node.left as usize
            } else {
                node.right() as usize
            };
        }
    }

    fn depth(&self) -> usize {
        let mut deepest = 0;
        let mut stack = vec![(0usize, 0usize)];
        while let Some((at, depth)) = stack.pop() {
            let node = &self.nodes[at];
            if node.feature == LEAF {
                deepest = deepest.max(depth);
            } else {
                stack.push((node.left as usize, depth + 1));
                stack.push((node.right() as usize, depth + 1));
            }
        }
        deepest
    }
}

/// A fitted forest.
#[derive(Debug, Clone)]
pub struct Forest {
    n_features: usize,
    trees: Vec<Tree>,
}

/// One feature of a product grid: its value at each coordinate of one axis.
#[derive(Debug, Clone, Copy)]
pub struct GridFeature<'a> {
    /// The axis this feature is a function of.
    pub axis: usize,
    /// The feature's value at each coordinate of that axis (`shape[axis]` values).
    pub values: &'a [f64],
}

/// Mean and standard deviation across trees, one value per point.
#[derive(Debug, Clone, PartialEq)]
pub struct MeanStd {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// The training data binned: `bins[f * n + i]` is sample `i`'s bin of feature `f`, and a
/// split after bin `b` of feature `f` sends `x <= thresholds[f][b]` left.
struct Binned {
    n: usize,
    bins: Vec<u16>,
    thresholds: Vec<Vec<f64>>,
}

fn bin_features(x: &[f64], n: usize, d: usize, max_bins: usize) -> Binned {
    let mut bins = vec![0u16; n * d];
    let mut thresholds = Vec::with_capacity(d);
    let mut column = vec![0.0f64; n];
    for f in 0..d {
        for (i, v) in column.iter_mut().enumerate() {
            *v = x[i * d + f];
        }
        let mut unique = column.clone();
        unique.sort_unstable_by(f64::total_cmp);
        unique.dedup();
        // Cut points: between consecutive distinct values, all of them when they fit, else
        // at evenly spaced ranks of the distinct values.
        let cuts: Vec<f64> = if unique.len() <= max_bins {
            unique.windows(2).map(|w| midpoint(w[0], w[1])).collect()
        } else {
            let mut cuts: Vec<f64> = (1..max_bins)
                .map(|k| {
                    let rank = k * unique.len() / max_bins;
                    midpoint(unique[rank - 1], unique[rank])
                })
                .collect();
            cuts.dedup();
            cuts
        };
        for (i, &v) in column.iter().enumerate() {
            bins[f * n + i] = cuts.partition_point(|&c| c < v) as u16;
        }
        thresholds.push(cuts);
    }
    Binned {
        n,
        bins,
        thresholds,
    }
}

fn midpoint(a: f64, b: f64) -> f64 {
    let m = a + (b - a) / 2.0;
    // As scikit-learn does: a midpoint that rounds up to `b` would send `b` left.
    if m >= b {
        a
    } else {
        m
    }
}

/// The best split of a node: the proxy improvement, the feature, and the last bin on the left.
struct Split {
    proxy: f64,
    feature: usize,
    bin: usize,
}

/// Features with at most this many bins are split with a per-node histogram; wider ones
/// (rows, columns) with a per-feature ordering of the samples.
const HISTOGRAM_BINS: usize = 64;

/// Grows trees on binned data. Each wide feature keeps its own ordering of the tree's
/// samples by bin, and every node owns the same range `start..end` of each ordering; a split
/// partitions every ordering stably, so no node ever sorts. Narrow features (headings,
/// pitches) are scanned through a histogram of the node's samples instead.
struct Grower<'a> {
    data: &'a Binned,
    y: &'a [f64],
    params: &'a ForestParams,
    /// Per feature, every sample sorted by bin (a counting sort, shared by all trees).
    sorted: &'a [Vec<u32>],
    /// Per feature, its ordering's index among the wide features (`None`: a histogram).
    ordering: Vec<Option<usize>>,
}

/// Samples of a node, with the totals of their weights and weighted targets.
struct NodeSums {
    count: usize,
    weight: f64,
    sum: f64,
}

/// Per-bin sums of a node's samples.
#[derive(Clone, Copy, Default)]
struct BinSums {
    count: usize,
    weight: f64,
    sum: f64,
}

/// What one tree's growth reuses from node to node.
struct Workspace {
    weights: Vec<u32>,
    /// Per sample: its bootstrap weight and weighted target, side by side (one gather).
    weighted: Vec<[f64; 2]>,
    /// `orderings x m` sample indices (at least one ordering: the node's members).
    orders: Vec<u32>,
    m: usize,
    goes_left: Vec<bool>,
    scratch: Vec<u32>,
    histogram: Vec<BinSums>,
    features: Vec<usize>,
}

impl<'a> Grower<'a> {
    fn new(
        data: &'a Binned,
        y: &'a [f64],
        params: &'a ForestParams,
        sorted: &'a [Vec<u32>],
    ) -> Self {
        let mut wide = 0;
        let ordering = data
            .thresholds
            .iter()
            .map(|cuts| {
                (cuts.len() + 1 > HISTOGRAM_BINS).then(|| {
                    wide += 1;
                    wide - 1
                })
            })
            .collect();
        Grower {
            data,
            y,
            params,
            sorted,
            ordering,
        }
    }

    fn workspace(&self, rng: &mut SplitMix64) -> Workspace {
        let n = self.data.n;
        let mut weights = vec![0u32; n];
        if self.params.bootstrap {
            for _ in 0..n {
                weights[rng.below(n)] += 1;
            }
        } else {
            weights.fill(1);
        }
        // Only drawn samples enter the tree (as in scikit-learn, where the others weigh 0).
        let m = weights.iter().filter(|&&w| w > 0).count();
        let wide: Vec<usize> = (0..self.ordering.len())
            .filter(|&f| self.ordering[f].is_some())
            .collect();
        let mut orders = Vec::with_capacity(wide.len().max(1) * m);
        for &f in &wide {
            orders.extend(self.sorted[f].iter().filter(|&&i| weights[i as usize] > 0));
        }
        if wide.is_empty() {
            orders.extend((0..n as u32).filter(|&i| weights[i as usize] > 0));
        }
        let weighted = weights
            .iter()
            .zip(self.y)
            .map(|(&w, &v)| [w as f64, w as f64 * v])
            .collect();
        Workspace {
            weights,
            weighted,
            orders,
            m,
            goes_left: vec![false; n],
            scratch: vec![0; m],
            histogram: vec![BinSums::default(); HISTOGRAM_BINS],
            features: (0..self.ordering.len()).collect(),
        }
    }

    fn grow(&self, rng: &mut SplitMix64) -> Tree {
        let n = self.data.n;
        let mut ws = self.workspace(rng);
        let m = ws.m;
        let mut nodes = vec![LEAF_NODE];
        // (node index, sample range, depth)
        let mut stack = vec![(0usize, 0usize, m, 0usize)];
        while let Some((at, start, end, depth)) = stack.pop() {
            let (mut weight, mut sum) = (0.0, 0.0);
            let (mut low, mut high) = (f64::INFINITY, f64::NEG_INFINITY);
            for &i in &ws.orders[start..end] {
                let (w, v) = (ws.weights[i as usize] as f64, self.y[i as usize]);
                weight += w;
                sum += w * v;
                low = low.min(v);
                high = high.max(v);
            }
            nodes[at].value = sum / weight;
            let count = end - start;
            let splittable = low < high
                && self.params.max_depth.is_none_or(|limit| depth < limit)
                && count >= self.params.min_samples_split
                && count >= 2 * self.params.min_samples_leaf;
            if !splittable {
                continue;
            }
            let node = NodeSums { count, weight, sum };
            let Some(split) = self.best_split(&mut ws, start, end, &node, rng) else {
                continue;
            };
            let bins = &self.data.bins[split.feature * n..(split.feature + 1) * n];
            for &i in &ws.orders[start..end] {
                ws.goes_left[i as usize] = bins[i as usize] as usize <= split.bin;
            }
            let mut n_left = 0;
            for order in ws.orders.chunks_exact_mut(m) {
                n_left = stable_partition(&mut order[start..end], &ws.goes_left, &mut ws.scratch);
            }
            let left = nodes.len();
            nodes.push(LEAF_NODE);
            nodes.push(LEAF_NODE);
            nodes[at] = Node {
                feature: split.feature as u32,
                left: left as u32,
                value: self.data.thresholds[split.feature][split.bin],
            };
            stack.push((left + 1, start + n_left, end, depth + 1));
            stack.push((left, start, start + n_left, depth + 1));
        }
        Tree { nodes }
    }

    /// The split maximising `S_L^2 / W_L + S_R^2 / W_R` (the squared-error reduction up to a
    /// constant) over the features in a random order; the first best wins ties, as in
    /// scikit-learn. Features constant in the node do not count toward `max_features`.
    fn best_split(
        &self,
        ws: &mut Workspace,
        start: usize,
        end: usize,
        node: &NodeSums,
        rng: &mut SplitMix64,
    ) -> Option<Split> {
        let n = self.data.n;
        let d = ws.features.len();
        let wanted = self.params.max_features.unwrap_or(d);
        let mut best: Option<Split> = None;
        let mut visited = 0;
        for k in 0..d {
            if visited >= wanted {
                break;
            }
            // A random permutation of the features, drawn as they are visited.
            let j = k + rng.below(d - k);
            ws.features.swap(k, j);
            let feature = ws.features[k];
            let bins = &self.data.bins[feature * n..(feature + 1) * n];
            let mut scan = SplitScan {
                node,
                leaf_min: self.params.min_samples_leaf,
                feature,
                left: BinSums::default(),
                groups: 0,
                best: &mut best,
            };
            match self.ordering[feature] {
                Some(o) => {
                    let members = &ws.orders[o * ws.m + start..o * ws.m + end];
                    let mut group = BinSums::default();
                    let mut bin = bins[members[0] as usize];
                    for &i in members {
                        let b = bins[i as usize];
                        if b != bin {
                            scan.add(bin as usize, group, false);
                            group = BinSums::default();
                            bin = b;
                        }
                        let [w, wy] = ws.weighted[i as usize];
                        group.count += 1;
                        group.weight += w;
                        group.sum += wy;
                    }
                    scan.add(bin as usize, group, true);
                }
                None => {
                    let n_bins = self.data.thresholds[feature].len() + 1;
                    let histogram = &mut ws.histogram[..n_bins];
                    histogram.fill(BinSums::default());
                    for &i in &ws.orders[start..end] {
                        let h = &mut histogram[bins[i as usize] as usize];
                        let [w, wy] = ws.weighted[i as usize];
                        h.count += 1;
                        h.weight += w;
                        h.sum += wy;
                    }
                    let last = histogram.iter().rposition(|h| h.count > 0).unwrap_or(0);
                    for (b, group) in histogram.iter().enumerate().take(last + 1) {
                        if group.count > 0 {
                            scan.add(b, *group, b == last);
                        }
                    }
                }
            }
            if scan.groups >= 2 {
                visited += 1; // a feature constant in the node does not count
            }
        }
        best
    }
}

/// Bins of one feature visited in increasing order, keeping the best split so far.
struct SplitScan<'s> {
    node: &'s NodeSums,
    leaf_min: usize,
    feature: usize,
    left: BinSums,
    groups: usize,
    best: &'s mut Option<Split>,
}

impl SplitScan<'_> {
    /// Adds the samples of `bin` to the left side, then tries the split after it.
    fn add(&mut self, bin: usize, group: BinSums, last: bool) {
        self.groups += 1;
        self.left.count += group.count;
        self.left.weight += group.weight;
        self.left.sum += group.sum;
        let left = &self.left;
        if last || left.count < self.leaf_min || self.node.count - left.count < self.leaf_min {
            return;
        }
        let right_sum = self.node.sum - left.sum;
        let proxy = left.sum * left.sum / left.weight
            + right_sum * right_sum / (self.node.weight - left.weight);
        if self.best.as_ref().is_none_or(|b| proxy > b.proxy) {
            *self.best = Some(Split {
                proxy,
                feature: self.feature,
                bin,
            });
        }
    }
}

const LEAF_NODE: Node = Node {
    feature: LEAF,
    left: 0,
    value: 0.0,
};

/// Moves the items flagged left to the front, keeping the order on both sides; returns
/// how many went left. Branch-free: the flags are unpredictable.
fn stable_partition(items: &mut [u32], goes_left: &[bool], scratch: &mut [u32]) -> usize {
    let mut left = 0;
    let mut right = 0;
    for k in 0..items.len() {
        let i = items[k];
        let flag = goes_left[i as usize] as usize;
        // `left <= k`: the slot was read already; a right item written there is overwritten
        // by a later left item or by the copy below.
        items[left] = i;
        scratch[right] = i;
        left += flag;
        right += 1 - flag;
    }
    items[left..].copy_from_slice(&scratch[..right]);
    left
}

/// Per feature, the sample indices sorted by bin (a counting sort).
fn sort_by_bins(data: &Binned) -> Vec<Vec<u32>> {
    let n = data.n;
    data.thresholds
        .iter()
        .enumerate()
        .map(|(f, cuts)| {
            let bins = &data.bins[f * n..(f + 1) * n];
            let mut starts = vec![0usize; cuts.len() + 2];
            for &b in bins {
                starts[b as usize + 1] += 1;
            }
            for b in 1..starts.len() {
                starts[b] += starts[b - 1];
            }
            let mut order = vec![0u32; n];
            for (i, &b) in bins.iter().enumerate() {
                order[starts[b as usize]] = i as u32;
                starts[b as usize] += 1;
            }
            order
        })
        .collect()
}

impl Forest {
    /// Fits a forest on `x` (`n` rows of `n_features` values, row-major) and `y` (`n` values).
    pub fn fit(x: &[f64], n_features: usize, y: &[f64], params: &ForestParams) -> Result<Forest> {
        if n_features == 0 {
            return Err(EalError::invalid("x", "needs at least one feature column"));
        }
        if y.is_empty() {
            return Err(EalError::invalid("y", "needs at least one sample"));
        }
        if x.len() != y.len() * n_features {
            return Err(EalError::invalid(
                "x",
                format!(
                    "expected {} rows of {n_features} features (one per target), got {} values",
                    y.len(),
                    x.len()
                ),
            ));
        }
        if let Some(k) = x.iter().position(|v| !v.is_finite()) {
            return Err(EalError::invalid(
                "x",
                format!(
                    "row {}, feature {} is {} (features must be finite)",
                    k / n_features,
                    k % n_features,
                    x[k]
                ),
            ));
        }
        if let Some(k) = y.iter().position(|v| !v.is_finite()) {
            return Err(EalError::invalid(
                "y",
                format!("value {k} is {} (targets must be finite)", y[k]),
            ));
        }
        params.validate(n_features)?;
        let data = bin_features(x, y.len(), n_features, params.max_bins);
        let mut seeds = SplitMix64::new(params.seed);
        let tree_seeds: Vec<u64> = (0..params.n_trees).map(|_| seeds.next_u64()).collect();
        let sorted = sort_by_bins(&data);
        let grower = Grower::new(&data, y, params, &sorted);
        let grow = |seed: &u64| grower.grow(&mut SplitMix64::new(Some(*seed)));
        let trees: Vec<Tree> = if params.threads == 1 {
            tree_seeds.iter().map(grow).collect()
        } else {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(params.threads)
                .build()
                .map_err(|e| EalError::invalid("threads", e.to_string()))?;
            pool.install(|| tree_seeds.par_iter().map(grow).collect())
        };
        Ok(Forest { n_features, trees })
    }

    /// Number of trees.
    pub fn n_trees(&self) -> usize {
        self.trees.len()
    }

    /// Number of features the forest was fitted on.
    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// Leaves of every tree, summed.
    pub fn n_leaves(&self) -> usize {
        self.trees
            .iter()
            .map(|t| t.nodes.iter().filter(|n| n.feature == LEAF).count())
            .sum()
    }

    /// The deepest leaf of any tree (a lone root has depth 0).
    pub fn depth(&self) -> usize {
        self.trees.iter().map(Tree::depth).max().unwrap_or(0)
    }

    fn check_rows(&self, x: &[f64]) -> Result<usize> {
        if !x.len().is_multiple_of(self.n_features) {
            return Err(EalError::invalid(
                "x",
                format!(
                    "expected rows of {} features, got {} values",
                    self.n_features,
                    x.len()
                ),
            ));
        }
        if let Some(k) = x.iter().position(|v| v.is_nan()) {
            return Err(EalError::invalid(
                "x",
                format!(
                    "row {}, feature {} is NaN",
                    k / self.n_features,
                    k % self.n_features
                ),
            ));
        }
        Ok(x.len() / self.n_features)
    }

    /// Every tree's prediction of every row: `T * m` values, tree-major.
    pub fn predict_trees(&self, x: &[f64]) -> Result<Vec<f64>> {
        let m = self.check_rows(x)?;
        let d = self.n_features;
        let mut out = Vec::with_capacity(self.trees.len() * m);
        for tree in &self.trees {
            out.extend((0..m).map(|i| tree.predict(&x[i * d..(i + 1) * d])));
        }
        Ok(out)
    }

    /// Mean and (population) standard deviation across trees of each row of `x`.
    pub fn predict(&self, x: &[f64]) -> Result<MeanStd> {
        let m = self.check_rows(x)?;
        let d = self.n_features;
        let mut moments = Moments::new(m);
        for (t, tree) in self.trees.iter().enumerate() {
            let weight = Moments::weight(t);
            for i in 0..m {
                let value = tree.predict(&x[i * d..(i + 1) * d]);
                Moments::add(&mut moments.mean[i], &mut moments.m2[i], value, weight);
            }
        }
        Ok(moments.finish(self.trees.len()))
    }

    /// Mean and standard deviation across trees at every point of a product grid, in
    /// row-major order of `shape`; feature `f` of the point at coordinates `c` is
    /// `features[f].values[c[features[f].axis]]`. Equal to [`Forest::predict`] on the
    /// grid's rows, at a cost of one descent per tree (per 64 combinations of the small axes)
    /// and one update per point and tree.
    pub fn predict_grid(&self, shape: &[usize], features: &[GridFeature<'_>]) -> Result<MeanStd> {
        if features.len() != self.n_features {
            return Err(EalError::invalid(
                "features",
                format!(
                    "the forest has {} features, the grid gives {}",
                    self.n_features,
                    features.len()
                ),
            ));
        }
        let mut points = 1usize;
        for &size in shape {
            points = points
                .checked_mul(size)
                .filter(|&p| p <= MAX_GRID_POINTS)
                .ok_or_else(|| {
                    EalError::invalid(
                        "shape",
                        format!("{shape:?} has more than {MAX_GRID_POINTS} points"),
                    )
                })?;
        }
        for (f, feature) in features.iter().enumerate() {
            if feature.axis >= shape.len() {
                return Err(EalError::invalid(
                    "features",
                    format!(
                        "feature {f} names axis {}, the grid has {} axes",
                        feature.axis,
                        shape.len()
                    ),
                ));
            }
            if feature.values.len() != shape[feature.axis] {
                return Err(EalError::invalid(
                    "features",
                    format!(
                        "feature {f} has {} values for axis {} of size {}",
                        feature.values.len(),
                        feature.axis,
                        shape[feature.axis]
                    ),
                ));
            }
            if let Some(v) = feature.values.iter().find(|v| v.is_nan()) {
                return Err(EalError::invalid(
                    "features",
                    format!("feature {f} has {v}"),
                ));
            }
        }
        let mut moments = Moments::new(points);
        let evaluator = GridEvaluator::new(shape, features);
        if points > 0 {
            evaluator.add_trees(&self.trees, &mut moments);
        }
        let out = moments.finish(self.trees.len());
        Ok(MeanStd {
            mean: evaluator.to_grid_order(out.mean),
            std: evaluator.to_grid_order(out.std),
        })
    }
}

/// Running mean and sum of squared deviations across trees, per point (Welford's update:
/// trees that agree give a standard deviation of exactly 0, which the sum of squares minus
/// the squared mean would not).
struct Moments {
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl Moments {
    fn new(points: usize) -> Self {
        Moments {
            mean: vec![0.0; points],
            m2: vec![0.0; points],
        }
    }

    /// The weight `1 / (t + 1)` of tree `t`'s value in the running mean.
    fn weight(tree: usize) -> f64 {
        1.0 / (tree + 1) as f64
    }

    #[inline(always)]
    fn add(mean: &mut f64, m2: &mut f64, value: f64, weight: f64) {
        let delta = value - *mean;
        *mean += delta * weight;
        *m2 += delta * (value - *mean);
    }

    fn finish(self, trees: usize) -> MeanStd {
        let t = trees as f64;
        let std = self.m2.iter().map(|q| (q / t).max(0.0).sqrt()).collect();
        MeanStd {
            mean: self.mean,
            std,
        }
    }
}

/// Evaluates trees over a product grid. Up to two "plane" axes, the largest ones whose
/// features are all monotone in the coordinate (a house's rows and columns), keep a
/// rectangle of allowed coordinates, since a threshold on a monotone feature cuts an interval
/// into two intervals; the combinations of the other axes (yaw, pitch) travel as a bit mask,
/// which a split on their features divides. A leaf then updates a rectangle of the plane of
/// each combination left in its mask: contiguous writes, each point and tree once, in tree
/// order (so the moments equal [`Forest::predict`]'s, bit for bit).
struct GridEvaluator<'a> {
    shape: &'a [usize],
    features: &'a [GridFeature<'a>],
    /// The plane axes (at most two); missing ones have size 1.
    plane: Vec<usize>,
    plane_size: [usize; 2],
    /// The other axes, in order; their combinations index the planes.
    others: Vec<usize>,
    /// Per feature: +1 non-decreasing, -1 non-increasing (plane axes only), 0 otherwise.
    direction: Vec<i8>,
}

impl<'a> GridEvaluator<'a> {
    fn new(shape: &'a [usize], features: &'a [GridFeature<'a>]) -> Self {
        let monotone = |values: &[f64]| -> i8 {
            if values.windows(2).all(|w| w[0] <= w[1]) {
                1
            } else if values.windows(2).all(|w| w[0] >= w[1]) {
                -1
            } else {
                0
            }
        };
        let trends: Vec<i8> = features.iter().map(|f| monotone(f.values)).collect();
        let mut candidates: Vec<usize> = (0..shape.len())
            .filter(|&a| {
                features
                    .iter()
                    .zip(&trends)
                    .all(|(f, &t)| f.axis != a || t != 0)
            })
            .collect();
        // The largest monotone axes; ties keep the earlier axis.
        candidates.sort_by_key(|&a| std::cmp::Reverse(shape[a]));
        let mut plane: Vec<usize> = candidates.into_iter().take(2).collect();
        plane.sort_unstable();
        let others: Vec<usize> = (0..shape.len()).filter(|a| !plane.contains(a)).collect();
        let mut plane_size = [1, 1];
        for (k, &a) in plane.iter().enumerate() {
            plane_size[k] = shape[a];
        }
        let direction = features
            .iter()
            .zip(&trends)
            .map(|(f, &t)| if plane.contains(&f.axis) { t } else { 0 })
            .collect();
        GridEvaluator {
            shape,
            features,
            plane,
            plane_size,
            others,
            direction,
        }
    }

    fn combinations(&self) -> usize {
        self.others.iter().map(|&a| self.shape[a]).product()
    }

    /// The coordinate of each of the other axes in combination `combo` (row-major).
    fn decode(&self, mut combo: usize, coords: &mut [usize]) {
        for (k, &a) in self.others.iter().enumerate().rev() {
            coords[k] = combo % self.shape[a];
            combo /= self.shape[a];
        }
    }

    /// Adds every tree, in order, to the plane of each combination of the other axes
    /// (`moments` is plane-major). Combinations go 64 at a time as a bit mask through one
    /// descent per tree: a split on an other axis's feature divides the mask.
    fn add_trees(&self, trees: &[Tree], moments: &mut Moments) {
        let [n0, n1] = self.plane_size;
        let per_plane = n0 * n1;
        let combinations = self.combinations();
        let mut coords = vec![0usize; self.others.len()];
        // (node, [lo0, hi0, lo1, hi1], combinations of this group still allowed)
        let mut stack: Vec<(usize, [usize; 4], u64)> = Vec::new();
        for first in (0..combinations).step_by(64) {
            let group = (combinations - first).min(64);
            // with_value[k][c]: the group's combinations whose coordinate on others[k] is c.
            let mut with_value: Vec<Vec<u64>> = self
                .others
                .iter()
                .map(|&a| vec![0u64; self.shape[a]])
                .collect();
            for bit in 0..group {
                self.decode(first + bit, &mut coords);
                for (k, &c) in coords.iter().enumerate() {
                    with_value[k][c] |= 1 << bit;
                }
            }
            let everything = if group == 64 {
                u64::MAX
            } else {
                (1u64 << group) - 1
            };
            for (t, tree) in trees.iter().enumerate() {
                let weight = Moments::weight(t);
                stack.push((0, [0, n0, 0, n1], everything));
                while let Some((at, rect, mask)) = stack.pop() {
                    let node = &tree.nodes[at];
                    if node.feature == LEAF {
                        let value = node.value;
                        let mut rest = mask;
                        while rest != 0 {
                            let bit = rest.trailing_zeros() as usize;
                            rest &= rest - 1;
                            let base = (first + bit) * per_plane;
                            for i0 in rect[0]..rect[1] {
                                let cells = base + i0 * n1 + rect[2]..base + i0 * n1 + rect[3];
                                let means = &mut moments.mean[cells.clone()];
                                for (mean, m2) in means.iter_mut().zip(&mut moments.m2[cells]) {
                                    Moments::add(mean, m2, value, weight);
                                }
                            }
                        }
                        continue;
                    }
                    let f = node.feature as usize;
                    let feature = &self.features[f];
                    let (left, right) = (node.left as usize, node.right() as usize);
                    match self.plane.iter().position(|&a| a == feature.axis) {
                        None => {
                            let k = self.others.iter().position(|&a| a == feature.axis);
                            let k = k.expect("an axis is a plane axis or an other axis");
                            let mut goes_left = 0u64;
                            for (c, &v) in feature.values.iter().enumerate() {
                                if v <= node.value {
                                    goes_left |= with_value[k][c];
                                }
                            }
                            if mask & !goes_left != 0 {
                                stack.push((right, rect, mask & !goes_left));
                            }
                            if mask & goes_left != 0 {
                                stack.push((left, rect, mask & goes_left));
                            }
                        }
                        Some(k) => {
                            let (lo, hi) = (rect[2 * k], rect[2 * k + 1]);
                            let span = &feature.values[lo..hi];
                            let goes_left = |v: &f64| *v <= node.value;
                            // Monotone values: the left side is a prefix or a suffix of [lo, hi).
                            let (to_left, to_right) = if self.direction[f] > 0 {
                                let cut = lo + span.partition_point(goes_left);
                                ((lo, cut), (cut, hi))
                            } else {
                                let cut = lo + span.partition_point(|v| !goes_left(v));
                                ((cut, hi), (lo, cut))
                            };
                            for (child, (a, b)) in [(right, to_right), (left, to_left)] {
                                if a < b {
                                    let mut r = rect;
                                    r[2 * k] = a;
                                    r[2 * k + 1] = b;
                                    stack.push((child, r, mask));
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// Plane-major values back in the row-major order of the grid.
    fn to_grid_order(&self, plane_major: Vec<f64>) -> Vec<f64> {
        if self
            .others
            .iter()
            .all(|&a| a < self.plane.first().copied().unwrap_or(0))
            || self.plane.is_empty()
        {
            return plane_major; // the planes already vary slowest-first as the grid does
        }
        let [n0, n1] = self.plane_size;
        let mut out = vec![0.0; plane_major.len()];
        let mut coords = vec![0usize; self.shape.len()];
        for (flat, slot) in out.iter_mut().enumerate() {
            let mut rest = flat;
            for a in (0..self.shape.len()).rev() {
                coords[a] = rest % self.shape[a];
                rest /= self.shape[a];
            }
            let mut combo = 0;
            for &a in &self.others {
                combo = combo * self.shape[a] + coords[a];
            }
            let i0 = self.plane.first().map_or(0, |&a| coords[a]);
            let i1 = self.plane.get(1).map_or(0, |&a| coords[a]);
            *slot = plane_major[(combo * n0 + i0) * n1 + i1];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(seed: u64) -> ForestParams {
        ForestParams {
            seed: Some(seed),
            ..ForestParams::default()
        }
    }

    /// A small 2-D problem: y = x0 + 2 x1 on a 6 x 5 grid.
    fn grid_data() -> (Vec<f64>, Vec<f64>) {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..6 {
            for j in 0..5 {
                x.extend([i as f64, j as f64 * 0.5]);
                y.push(i as f64 + 2.0 * j as f64 * 0.5);
            }
        }
        (x, y)
    }

    #[test]
    fn without_bootstrap_trees_interpolate_distinct_points() {
        let (x, y) = grid_data();
        let p = ForestParams {
            bootstrap: false,
            n_trees: 5,
            ..params(1)
        };
        let forest = Forest::fit(&x, 2, &y, &p).unwrap();
        let out = forest.predict(&x).unwrap();
        for (m, t) in out.mean.iter().zip(&y) {
            assert!((m - t).abs() < 1e-12);
        }
        assert!(out.std.iter().all(|s| *s < 1e-9));
    }

    #[test]
    fn constant_target_gives_one_leaf_per_tree() {
        let (x, _) = grid_data();
        let y = vec![3.5; 30];
        let forest = Forest::fit(&x, 2, &y, &params(2)).unwrap();
        assert_eq!(forest.n_leaves(), forest.n_trees());
        assert_eq!(forest.depth(), 0);
        assert!(forest.predict(&x).unwrap().mean.iter().all(|m| *m == 3.5));
    }

    #[test]
    fn grid_equals_pointwise() {
        let (x, y) = grid_data();
        let forest = Forest::fit(&x, 2, &y, &params(3)).unwrap();
        let rows: Vec<f64> = (0..6).map(|i| i as f64).collect();
        let cols: Vec<f64> = (0..5).map(|j| j as f64 * 0.5).collect();
        let features = [
            GridFeature {
                axis: 0,
                values: &rows,
            },
            GridFeature {
                axis: 1,
                values: &cols,
            },
        ];
        let grid = forest.predict_grid(&[6, 5], &features).unwrap();
        let points = forest.predict(&x).unwrap();
        assert_eq!(grid, points);
    }

    #[test]
    fn same_seed_same_forest_on_any_thread_count() {
        let (x, y) = grid_data();
        let a = Forest::fit(&x, 2, &y, &params(4)).unwrap();
        let b = Forest::fit(
            &x,
            2,
            &y,
            &ForestParams {
                threads: 2,
                ..params(4)
            },
        )
        .unwrap();
        assert_eq!(a.predict(&x).unwrap(), b.predict(&x).unwrap());
        let c = Forest::fit(&x, 2, &y, &params(5)).unwrap();
        assert_ne!(a.predict(&x).unwrap(), c.predict(&x).unwrap());
    }

    #[test]
    fn limits_are_kept() {
        let (x, y) = grid_data();
        let stumps = Forest::fit(
            &x,
            2,
            &y,
            &ForestParams {
                max_depth: Some(1),
                ..params(6)
            },
        )
        .unwrap();
        assert_eq!(stumps.depth(), 1);
        assert_eq!(stumps.n_leaves(), 2 * stumps.n_trees());
        let big_leaves = Forest::fit(
            &x,
            2,
            &y,
            &ForestParams {
                min_samples_leaf: 8,
                bootstrap: false,
                n_trees: 1,
                ..params(6)
            },
        )
        .unwrap();
        assert!(big_leaves.n_leaves() <= 30 / 8);
    }

    #[test]
    fn many_distinct_values_are_binned() {
        let n = 2000;
        let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin() * 10.0).collect();
        let y: Vec<f64> = x.iter().map(|v| v * v).collect();
        let forest = Forest::fit(
            &x,
            1,
            &y,
            &ForestParams {
                max_bins: 16,
                n_trees: 3,
                ..params(7)
            },
        )
        .unwrap();
        // At most 16 bins: at most 16 leaves per tree.
        assert!(forest.n_leaves() <= 3 * 16);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let (x, y) = grid_data();
        assert!(Forest::fit(&x, 2, &y[..29], &params(0)).is_err());
        assert!(Forest::fit(&x, 0, &y, &params(0)).is_err());
        assert!(Forest::fit(&[], 2, &[], &params(0)).is_err());
        let mut bad = x.clone();
        bad[3] = f64::NAN;
        assert!(Forest::fit(&bad, 2, &y, &params(0)).is_err());
        let mut bad_y = y.clone();
        bad_y[0] = f64::INFINITY;
        assert!(Forest::fit(&x, 2, &bad_y, &params(0)).is_err());
        for p in [
            ForestParams {
                n_trees: 0,
                ..params(0)
            },
            ForestParams {
                max_features: Some(3),
                ..params(0)
            },
            ForestParams {
                min_samples_split: 1,
                ..params(0)
            },
            ForestParams {
                min_samples_leaf: 0,
                ..params(0)
            },
            ForestParams {
                max_bins: 1,
                ..params(0)
            },
            ForestParams {
                n_trees: MAX_TREES + 1,
                ..params(0)
            },
            ForestParams {
                threads: 1 << 40,
                ..params(0)
            },
        ] {
            assert!(Forest::fit(&x, 2, &y, &p).is_err(), "{p:?}");
        }
        let forest = Forest::fit(&x, 2, &y, &params(0)).unwrap();
        assert!(forest.predict(&x[..3]).is_err());
        let side = vec![0.0; 1 << 14];
        let huge = forest.predict_grid(
            &[1 << 14, 1 << 14],
            &[
                GridFeature {
                    axis: 0,
                    values: &side,
                },
                GridFeature {
                    axis: 1,
                    values: &side,
                },
            ],
        );
        assert!(huge.unwrap_err().to_string().contains("more than"));
        let rows = [0.0; 6];
        let short = [0.0; 4];
        assert!(forest
            .predict_grid(
                &[6, 5],
                &[
                    GridFeature {
                        axis: 0,
                        values: &rows
                    },
                    GridFeature {
                        axis: 1,
                        values: &short
                    }
                ]
            )
            .is_err());
        assert!(forest
            .predict_grid(
                &[6, 5],
                &[GridFeature {
                    axis: 0,
                    values: &rows
                }]
            )
            .is_err());
    }
}
