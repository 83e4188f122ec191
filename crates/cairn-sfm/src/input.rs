//! What the mapper starts from — cameras, keypoints per image, matches per image pair — and the tracks
//! built from the verified matches (the correspondence graph).

use std::collections::HashMap;

use cairn_core::{Camera, CameraId, ImageId};
use nalgebra::Vector2;

use crate::SfmError;
use crate::verification::PairGeometry;

/// One image: its camera, keypoints in pixels (Cairn's convention) and optionally their colours.
#[derive(Clone, Debug, PartialEq)]
pub struct InputImage {
    pub id: ImageId,
    pub name: String,
    pub camera_id: CameraId,
    pub keypoints: Vec<Vector2<f64>>,
    /// One colour per keypoint (for the point cloud), or empty.
    pub colors: Vec<[u8; 3]>,
}

/// The matches of one image pair: `(keypoint in a, keypoint in b)`. Putative matches may hold outliers:
/// the mapper verifies such a pair geometrically first ([`crate::verify_pair`]).
#[derive(Clone, Debug, PartialEq)]
pub struct PairInput {
    pub image_a: ImageId,
    pub image_b: ImageId,
    pub matches: Vec<(u32, u32)>,
    /// The pair's verified geometry (a feature database's `two_view_geometries`): `matches` are its
    /// inliers, which the mapper takes as they are, with the geometry's configuration and pose.
    pub geometry: Option<PairGeometry>,
}

/// The mapper's input, independent of where the matches come from (a course match file, a feature
/// matcher, a synthetic scene).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MatchGraph {
    pub cameras: Vec<Camera>,
    pub images: Vec<InputImage>,
    pub pairs: Vec<PairInput>,
}

impl MatchGraph {
    /// Checks that every pair names two distinct known images and keypoints within range, and that every
    /// image's camera exists.
    pub fn validate(&self) -> Result<(), SfmError> {
        let mut by_id: HashMap<ImageId, usize> = HashMap::new();
        for image in &self.images {
            if by_id.insert(image.id, image.keypoints.len()).is_some() {
                return Err(SfmError::BadInput(format!(
                    "image {} listed twice",
                    image.id
                )));
            }
            if !self.cameras.iter().any(|c| c.id == image.camera_id) {
                return Err(SfmError::BadInput(format!(
                    "image {} uses camera {}, which is not given",
                    image.id, image.camera_id
                )));
            }
            if !image.colors.is_empty() && image.colors.len() != image.keypoints.len() {
                return Err(SfmError::BadInput(format!(
                    "image {}: {} colours for {} keypoints",
                    image.id,
                    image.colors.len(),
                    image.keypoints.len()
                )));
            }
        }
        for pair in &self.pairs {
            let (Some(&na), Some(&nb)) = (by_id.get(&pair.image_a), by_id.get(&pair.image_b))
            else {
                return Err(SfmError::UnknownImage(pair.image_a, pair.image_b));
            };
            if pair.image_a == pair.image_b {
                return Err(SfmError::BadInput(format!(
                    "pair ({}, {}) matches an image with itself",
                    pair.image_a, pair.image_b
                )));
            }
            for &(ia, ib) in &pair.matches {
                for (image, index, n) in [(pair.image_a, ia, na), (pair.image_b, ib, nb)] {
                    if index as usize >= n {
                        return Err(SfmError::KeypointOutOfRange {
                            image,
                            index,
                            num_keypoints: n,
                            image_a: pair.image_a,
                            image_b: pair.image_b,
                        });
                    }
                }
            }
        }
        Ok(())
    }
}

/// An observation in the correspondence graph: keypoint `1` of image `0`.
pub type Node = (ImageId, u32);

/// Tracks: the connected components of the verified matches, split so that no track holds two
/// keypoints of one image.
#[derive(Clone, Debug, Default)]
pub struct Tracks {
    pub tracks: Vec<Vec<Node>>,
    pub track_of: HashMap<Node, usize>,
    /// Matches dropped because they would join two keypoints of one image into a track.
    pub num_conflicts: usize,
}

impl Tracks {
    /// Builds tracks by union-find over `pairs` (each `(a, b, matches)`), in the order given — callers pass
    /// the best-verified pairs first, so that when two matches conflict the better-supported one wins. A
    /// union that would put two keypoints of the same image in one track is refused: that splits the
    /// conflicting track at its weakest link instead of keeping an inconsistent one.
    pub fn build<'a>(
        pairs: impl IntoIterator<Item = (ImageId, ImageId, &'a [(u32, u32)])>,
    ) -> Self {
        let mut index: HashMap<Node, usize> = HashMap::new();
        let mut nodes: Vec<Node> = Vec::new();
        let mut parent: Vec<usize> = Vec::new();
        // Per root: the images in its component, sorted (small: one entry per image).
        let mut images: Vec<Vec<ImageId>> = Vec::new();
        let mut num_conflicts = 0;
        let mut id_of = |n: Node,
                         nodes: &mut Vec<Node>,
                         parent: &mut Vec<usize>,
                         images: &mut Vec<Vec<ImageId>>| {
            *index.entry(n).or_insert_with(|| {
                nodes.push(n);
                parent.push(parent.len());
                images.push(vec![n.0]);
                nodes.len() - 1
            })
        };
        fn find(parent: &mut [usize], mut x: usize) -> usize {
            while parent[x] != x {
                parent[x] = parent[parent[x]];
                x = parent[x];
            }
            x
        }
        for (a, b, matches) in pairs {
            for &(ia, ib) in matches {
                let na = id_of((a, ia), &mut nodes, &mut parent, &mut images);
                let nb = id_of((b, ib), &mut nodes, &mut parent, &mut images);
                let (ra, rb) = (find(&mut parent, na), find(&mut parent, nb));
                if ra == rb {
                    continue;
                }
                if images[ra].iter().any(|i| images[rb].contains(i)) {
                    num_conflicts += 1;
                    continue;
                }
                let (big, small) = if images[ra].len() >= images[rb].len() {
                    (ra, rb)
                } else {
                    (rb, ra)
                };
                parent[small] = big;
                let moved = std::mem::take(&mut images[small]);
                images[big].extend(moved);
            }
        }
        let mut track_of_root: HashMap<usize, usize> = HashMap::new();
        let mut tracks: Vec<Vec<Node>> = Vec::new();
        let mut track_of = HashMap::new();
        for (i, &node) in nodes.iter().enumerate() {
            let root = find(&mut parent, i);
            let t = *track_of_root.entry(root).or_insert_with(|| {
                tracks.push(Vec::new());
                tracks.len() - 1
            });
            tracks[t].push(node);
            track_of.insert(node, t);
        }
        Self {
            tracks,
            track_of,
            num_conflicts,
        }
    }

    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conflicting_matches_split_tracks() {
        let (a, b, c) = (ImageId(1), ImageId(2), ImageId(3));
        let ab = [(0, 0), (1, 1)];
        let bc = [(0, 5), (1, 6)];
        // (a,0)-(b,0)-(c,5) and a second match c5 - a1 would join a0 and a1: refused.
        let ca = [(5, 1)];
        let t = Tracks::build([(a, b, &ab[..]), (b, c, &bc[..]), (c, a, &ca[..])]);
        assert_eq!(t.num_conflicts, 1);
        assert_eq!(t.len(), 2);
        for track in &t.tracks {
            let mut imgs: Vec<_> = track.iter().map(|n| n.0).collect();
            imgs.sort();
            imgs.dedup();
            assert_eq!(imgs.len(), track.len(), "one keypoint per image");
        }
    }
}
