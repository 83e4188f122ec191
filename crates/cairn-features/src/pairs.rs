//! Which image pairs to match: all of them, each image with its next `n` (video or ordered captures), or
//! the pairs named in a file (one `name1 name2` per line, COLMAP's format).

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use crate::FeaturesError;

/// How pairs are chosen, over images indexed `0..n` in name order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PairSelection {
    Exhaustive,
    /// Each image with the next `overlap` images.
    Sequential {
        overlap: usize,
    },
    /// Explicit pairs of indices.
    List(Vec<(usize, usize)>),
}

impl PairSelection {
    /// The pairs `(i, j)` with `i < j`, sorted and without duplicates or self-pairs.
    pub fn pairs(&self, n: usize) -> Vec<(usize, usize)> {
        match self {
            PairSelection::Exhaustive => exhaustive_pairs(n),
            PairSelection::Sequential { overlap } => sequential_pairs(n, *overlap),
            PairSelection::List(list) => {
                let set: BTreeSet<(usize, usize)> = list
                    .iter()
                    .filter(|&&(i, j)| i != j && i < n && j < n)
                    .map(|&(i, j)| (i.min(j), i.max(j)))
                    .collect();
                set.into_iter().collect()
            }
        }
    }
}

/// Every pair `(i, j)`, `i < j`.
pub fn exhaustive_pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .collect()
}

/// Each image with its next `overlap` images.
pub fn sequential_pairs(n: usize, overlap: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|i| (i + 1..n.min(i + 1 + overlap)).map(move |j| (i, j)))
        .collect()
}

/// Reads a pair list (`name1 name2` per line; blank lines and `#` comments skipped) against the image
/// names; an unknown name is an error naming the file and line.
pub fn read_pair_list(path: &Path, names: &[String]) -> Result<PairSelection, FeaturesError> {
    let text = std::fs::read_to_string(path).map_err(|source| FeaturesError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_pair_list(&text, path, names)
}

/// As [`read_pair_list`], from text.
pub fn parse_pair_list(
    text: &str,
    path: &Path,
    names: &[String],
) -> Result<PairSelection, FeaturesError> {
    let index: HashMap<&str, usize> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    let mut pairs = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let err = |reason: String| FeaturesError::PairList {
            path: path.to_path_buf(),
            line: k + 1,
            reason,
        };
        let mut it = line.split_whitespace();
        let (Some(a), Some(b)) = (it.next(), it.next()) else {
            return Err(err("expected two image names".into()));
        };
        let ia = *index
            .get(a)
            .ok_or_else(|| err(format!("unknown image {a:?}")))?;
        let ib = *index
            .get(b)
            .ok_or_else(|| err(format!("unknown image {b:?}")))?;
        pairs.push((ia, ib));
    }
    Ok(PairSelection::List(pairs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts() {
        assert_eq!(exhaustive_pairs(47).len(), 47 * 46 / 2);
        assert_eq!(
            sequential_pairs(5, 2),
            vec![(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]
        );
        let l = PairSelection::List(vec![(2, 1), (1, 2), (3, 3), (0, 9)]);
        assert_eq!(l.pairs(4), vec![(1, 2)]);
    }

    #[test]
    fn pair_list_errors_name_the_line() {
        let names = vec!["a.png".to_string(), "b.png".to_string()];
        let ok = parse_pair_list("# c\na.png b.png\n\n", Path::new("p.txt"), &names).unwrap();
        assert_eq!(ok.pairs(2), vec![(0, 1)]);
        let e = parse_pair_list("a.png b.png\na.png c.png\n", Path::new("p.txt"), &names)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("p.txt") && e.contains("line 2") && e.contains("c.png"),
            "{e}"
        );
    }
}
