use cairn_core::{Camera, CameraId, ImageId, Point3DId, Rigid3};
use indexmap::IndexMap;
use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::SceneError;

/// One keypoint of an image: its pixel (COLMAP's convention, first pixel centre at (0.5, 0.5)) and the
/// 3-D point it observes, if any.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Point2D {
    pub xy: Vector2<f64>,
    pub point3d_id: Option<Point3DId>,
}

impl Point2D {
    pub fn new(xy: Vector2<f64>) -> Self {
        Self {
            xy,
            point3d_id: None,
        }
    }
}

/// An image: a name, the camera that took it, its pose and its keypoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Image {
    id: ImageId,
    /// The file name, relative to the image folder.
    pub name: String,
    camera_id: CameraId,
    /// The pose: `x_cam = cam_from_world.apply(x_world)`.
    pub cam_from_world: Rigid3,
    registered: bool,
    points2d: Vec<Point2D>,
}

impl Image {
    /// An image with keypoints that observe no 3-D point yet. New images are registered (they have a pose).
    pub fn new(
        id: ImageId,
        name: impl Into<String>,
        camera_id: CameraId,
        cam_from_world: Rigid3,
        keypoints: impl IntoIterator<Item = Vector2<f64>>,
    ) -> Self {
        let points2d = keypoints.into_iter().map(Point2D::new).collect();
        Self::with_points2d(id, name, camera_id, cam_from_world, points2d)
    }

    /// An image whose keypoints may already name 3-D points, as read from a model file. The names are
    /// checked against the tracks by [`Reconstruction::from_parts`].
    pub fn with_points2d(
        id: ImageId,
        name: impl Into<String>,
        camera_id: CameraId,
        cam_from_world: Rigid3,
        points2d: Vec<Point2D>,
    ) -> Self {
        Self {
            id,
            name: name.into(),
            camera_id,
            cam_from_world,
            registered: true,
            points2d,
        }
    }

    pub fn id(&self) -> ImageId {
        self.id
    }
    pub fn camera_id(&self) -> CameraId {
        self.camera_id
    }
    pub fn is_registered(&self) -> bool {
        self.registered
    }
    pub fn points2d(&self) -> &[Point2D] {
        &self.points2d
    }
    pub fn point2d(&self, idx: u32) -> Option<&Point2D> {
        self.points2d.get(idx as usize)
    }
    /// How many keypoints observe a 3-D point.
    pub fn num_points3d(&self) -> usize {
        self.points2d
            .iter()
            .filter(|p| p.point3d_id.is_some())
            .count()
    }
}

/// One observation of a 3-D point: keypoint `point2d_idx` of image `image_id`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TrackElement {
    pub image_id: ImageId,
    pub point2d_idx: u32,
}

impl TrackElement {
    pub fn new(image_id: ImageId, point2d_idx: u32) -> Self {
        Self {
            image_id,
            point2d_idx,
        }
    }
}

/// A 3-D point: position in the world, colour, mean reprojection error in pixels and its track.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Point3D {
    pub xyz: Vector3<f64>,
    pub color: [u8; 3],
    /// Mean reprojection error over the track, in pixels (COLMAP's `ERROR`); -1 when unknown.
    pub error: f64,
    track: Vec<TrackElement>,
}

impl Point3D {
    /// A point with its track, as read from a model file (checked by [`Reconstruction::from_parts`]).
    pub fn new(xyz: Vector3<f64>, color: [u8; 3], error: f64, track: Vec<TrackElement>) -> Self {
        Self {
            xyz,
            color,
            error,
            track,
        }
    }
    pub fn track(&self) -> &[TrackElement] {
        &self.track
    }
}

/// Cameras, images and 3-D points with consistent tracks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Reconstruction {
    cameras: IndexMap<CameraId, Camera>,
    images: IndexMap<ImageId, Image>,
    points3d: IndexMap<Point3DId, Point3D>,
    next_point3d_id: u64,
}

impl Reconstruction {
    pub fn new() -> Self {
        Self::default()
    }

    /// A model from its parts in the order given (a reader's file order), after checking that every image's
    /// camera exists, every track element names an existing keypoint that names the point back, and every
    /// keypoint that names a point is in that point's track.
    pub fn from_parts(
        cameras: Vec<Camera>,
        images: Vec<Image>,
        points3d: Vec<(Point3DId, Point3D)>,
    ) -> Result<Self, SceneError> {
        let mut rec = Self::new();
        for camera in cameras {
            rec.add_camera(camera)?;
        }
        for image in images {
            if !rec.cameras.contains_key(&image.camera_id) {
                return Err(SceneError::MissingCamera(image.camera_id));
            }
            if rec.images.contains_key(&image.id) {
                return Err(SceneError::DuplicateImage(image.id));
            }
            rec.images.insert(image.id, image);
        }
        let mut seen = std::collections::HashSet::new();
        for (id, point) in points3d {
            if rec.points3d.contains_key(&id) {
                return Err(SceneError::DuplicatePoint(id));
            }
            if point.track.is_empty() {
                return Err(SceneError::EmptyTrack);
            }
            check_finite_point(id, &point.xyz)?;
            seen.clear();
            for el in &point.track {
                let p2d = rec.point2d_of(el)?;
                if p2d.point3d_id != Some(id) {
                    return Err(SceneError::InconsistentObservation {
                        image: el.image_id,
                        point2d_idx: el.point2d_idx,
                        point: id,
                    });
                }
                if !seen.insert(*el) {
                    return Err(SceneError::DuplicateTrackElement {
                        image: el.image_id,
                        point2d_idx: el.point2d_idx,
                        point: id,
                    });
                }
            }
            rec.next_point3d_id = rec.next_point3d_id.max(id.0.saturating_add(1));
            rec.points3d.insert(id, point);
        }
        // Every keypoint that names a point must be in that point's track. Counting suffices: the tracks
        // were checked to name keypoints that name them back, without duplicates.
        let named: usize = rec.images.values().map(Image::num_points3d).sum();
        if named != rec.num_observations() {
            for image in rec.images.values() {
                for (idx, p2d) in image.points2d.iter().enumerate() {
                    let Some(pid) = p2d.point3d_id else { continue };
                    let el = TrackElement::new(image.id, idx as u32);
                    let in_track = rec
                        .points3d
                        .get(&pid)
                        .is_some_and(|p| p.track.contains(&el));
                    if !in_track {
                        return Err(SceneError::InconsistentObservation {
                            image: image.id,
                            point2d_idx: idx as u32,
                            point: pid,
                        });
                    }
                }
            }
        }
        Ok(rec)
    }

    // ---- access ----

    pub fn cameras(&self) -> impl ExactSizeIterator<Item = &Camera> {
        self.cameras.values()
    }
    pub fn camera(&self, id: CameraId) -> Option<&Camera> {
        self.cameras.get(&id)
    }
    /// Intrinsics may change freely (refinement); the camera's id may not.
    pub fn camera_params_mut(&mut self, id: CameraId) -> Option<&mut Vec<f64>> {
        self.cameras.get_mut(&id).map(|c| &mut c.params)
    }
    pub fn images(&self) -> impl ExactSizeIterator<Item = &Image> {
        self.images.values()
    }
    pub fn image(&self, id: ImageId) -> Option<&Image> {
        self.images.get(&id)
    }
    pub fn registered_images(&self) -> impl Iterator<Item = &Image> {
        self.images.values().filter(|i| i.registered)
    }
    pub fn points3d(&self) -> impl ExactSizeIterator<Item = (Point3DId, &Point3D)> {
        self.points3d.iter().map(|(id, p)| (*id, p))
    }
    pub fn point3d(&self, id: Point3DId) -> Option<&Point3D> {
        self.points3d.get(&id)
    }
    pub fn num_cameras(&self) -> usize {
        self.cameras.len()
    }
    pub fn num_images(&self) -> usize {
        self.images.len()
    }
    pub fn num_reg_images(&self) -> usize {
        self.registered_images().count()
    }
    pub fn num_points3d(&self) -> usize {
        self.points3d.len()
    }
    /// The sum of all track lengths.
    pub fn num_observations(&self) -> usize {
        self.points3d.values().map(|p| p.track.len()).sum()
    }

    // ---- edits that cannot break consistency ----

    /// Pose of an image; `None` if it does not exist.
    pub fn set_pose(&mut self, id: ImageId, cam_from_world: Rigid3) -> Option<()> {
        self.images
            .get_mut(&id)
            .map(|i| i.cam_from_world = cam_from_world)
    }
    /// Position, colour and error of a point (not its track).
    pub fn point3d_attrs_mut(
        &mut self,
        id: Point3DId,
    ) -> Option<(&mut Vector3<f64>, &mut [u8; 3], &mut f64)> {
        self.points3d
            .get_mut(&id)
            .map(|p| (&mut p.xyz, &mut p.color, &mut p.error))
    }

    // ---- edits that keep tracks and keypoints consistent ----

    pub fn add_camera(&mut self, camera: Camera) -> Result<(), SceneError> {
        if self.cameras.contains_key(&camera.id) {
            return Err(SceneError::DuplicateCamera(camera.id));
        }
        self.cameras.insert(camera.id, camera);
        Ok(())
    }

    /// Adds an image whose keypoints observe no point yet.
    pub fn add_image(&mut self, mut image: Image) -> Result<(), SceneError> {
        if self.images.contains_key(&image.id) {
            return Err(SceneError::DuplicateImage(image.id));
        }
        if !self.cameras.contains_key(&image.camera_id) {
            return Err(SceneError::MissingCamera(image.camera_id));
        }
        for p in &mut image.points2d {
            p.point3d_id = None;
        }
        self.images.insert(image.id, image);
        Ok(())
    }

    /// Marks an image registered (its pose is known).
    pub fn register_image(&mut self, id: ImageId) -> Result<(), SceneError> {
        self.images
            .get_mut(&id)
            .ok_or(SceneError::MissingImage(id))?
            .registered = true;
        Ok(())
    }

    /// Marks an image unregistered and removes all its observations (points left with fewer than two
    /// observations are deleted, as in [`Self::remove_observation`]).
    pub fn deregister_image(&mut self, id: ImageId) -> Result<(), SceneError> {
        let image = self.images.get(&id).ok_or(SceneError::MissingImage(id))?;
        let observed: Vec<u32> = (0..image.points2d.len() as u32)
            .filter(|&i| image.points2d[i as usize].point3d_id.is_some())
            .collect();
        for idx in observed {
            self.remove_observation(id, idx)?;
        }
        if let Some(image) = self.images.get_mut(&id) {
            image.registered = false;
        }
        Ok(())
    }

    /// Adds a point observed by `track` (at least one element, each a free keypoint) and returns its id.
    pub fn add_point3d(
        &mut self,
        xyz: Vector3<f64>,
        color: [u8; 3],
        track: Vec<TrackElement>,
    ) -> Result<Point3DId, SceneError> {
        if track.is_empty() {
            return Err(SceneError::EmptyTrack);
        }
        let id = Point3DId(self.next_point3d_id);
        check_finite_point(id, &xyz)?;
        for (i, el) in track.iter().enumerate() {
            if let Some(existing) = self.point2d_of(el)?.point3d_id {
                return Err(SceneError::Point2DTaken {
                    image: el.image_id,
                    point2d_idx: el.point2d_idx,
                    existing,
                });
            }
            if track[..i].contains(el) {
                return Err(SceneError::DuplicateTrackElement {
                    image: el.image_id,
                    point2d_idx: el.point2d_idx,
                    point: id,
                });
            }
        }
        for el in &track {
            self.point2d_mut(el).point3d_id = Some(id);
        }
        self.points3d
            .insert(id, Point3D::new(xyz, color, -1.0, track));
        self.next_point3d_id += 1;
        Ok(id)
    }

    /// Adds the free keypoint `el` to the track of `point`.
    pub fn add_observation(
        &mut self,
        point: Point3DId,
        el: TrackElement,
    ) -> Result<(), SceneError> {
        if !self.points3d.contains_key(&point) {
            return Err(SceneError::MissingPoint(point));
        }
        if let Some(existing) = self.point2d_of(&el)?.point3d_id {
            return Err(SceneError::Point2DTaken {
                image: el.image_id,
                point2d_idx: el.point2d_idx,
                existing,
            });
        }
        self.point2d_mut(&el).point3d_id = Some(point);
        if let Some(p) = self.points3d.get_mut(&point) {
            p.track.push(el);
        }
        Ok(())
    }

    /// Removes the observation of keypoint `point2d_idx` of `image`. A point left with fewer than two
    /// observations no longer constrains anything and is deleted; the return value says whether it was.
    pub fn remove_observation(
        &mut self,
        image: ImageId,
        point2d_idx: u32,
    ) -> Result<bool, SceneError> {
        let el = TrackElement::new(image, point2d_idx);
        let point = self
            .point2d_of(&el)?
            .point3d_id
            .ok_or(SceneError::Point2DFree { image, point2d_idx })?;
        let p = self
            .points3d
            .get_mut(&point)
            .ok_or(SceneError::MissingPoint(point))?;
        if p.track.len() <= 2 {
            self.delete_point3d(point)?;
            return Ok(true);
        }
        p.track.retain(|e| *e != el);
        self.point2d_mut(&el).point3d_id = None;
        Ok(false)
    }

    /// Deletes a point and frees the keypoints of its track.
    pub fn delete_point3d(&mut self, id: Point3DId) -> Result<Point3D, SceneError> {
        // swap_remove is O(1) and deterministic; unchanged models keep their file order.
        let point = self
            .points3d
            .swap_remove(&id)
            .ok_or(SceneError::MissingPoint(id))?;
        for el in &point.track {
            if let Some(image) = self.images.get_mut(&el.image_id)
                && let Some(p2d) = image.points2d.get_mut(el.point2d_idx as usize)
            {
                p2d.point3d_id = None;
            }
        }
        Ok(point)
    }

    /// Merges two points into a new one: the union of their tracks, at the track-length-weighted mean of
    /// their positions and colours. Returns the new point's id.
    pub fn merge_points3d(&mut self, a: Point3DId, b: Point3DId) -> Result<Point3DId, SceneError> {
        if a == b {
            return Err(SceneError::DuplicatePoint(a));
        }
        let pa = self.points3d.get(&a).ok_or(SceneError::MissingPoint(a))?;
        let pb = self.points3d.get(&b).ok_or(SceneError::MissingPoint(b))?;
        let (wa, wb) = (pa.track.len() as f64, pb.track.len() as f64);
        let xyz = (pa.xyz * wa + pb.xyz * wb) / (wa + wb);
        let mut color = [0u8; 3];
        for (c, (ca, cb)) in color.iter_mut().zip(pa.color.iter().zip(&pb.color)) {
            *c = ((*ca as f64 * wa + *cb as f64 * wb) / (wa + wb)).round() as u8;
        }
        let pa = self.delete_point3d(a)?;
        let pb = self.delete_point3d(b)?;
        let mut track = pa.track;
        track.extend(pb.track);
        self.add_point3d(xyz, color, track)
    }

    /// Recomputes every point's error as the mean reprojection error (pixels) over its track, from the
    /// current poses and intrinsics. Returns the mean over all observations.
    pub fn update_reprojection_errors(&mut self) -> f64 {
        let mut total = 0.0;
        let mut count = 0usize;
        for point in self.points3d.values_mut() {
            let mut sum = 0.0;
            let mut n = 0usize;
            for el in &point.track {
                let Some(image) = self.images.get(&el.image_id) else {
                    continue;
                };
                let Some(camera) = self.cameras.get(&image.camera_id) else {
                    continue;
                };
                let Some(p2d) = image.points2d.get(el.point2d_idx as usize) else {
                    continue;
                };
                let in_cam = image.cam_from_world.apply(&point.xyz);
                let err = match camera.img_from_cam(&in_cam) {
                    Some(px) => (px - p2d.xy).norm(),
                    None => f64::INFINITY,
                };
                sum += err;
                n += 1;
            }
            point.error = if n > 0 { sum / n as f64 } else { -1.0 };
            total += sum;
            count += n;
        }
        if count > 0 { total / count as f64 } else { 0.0 }
    }

    fn point2d_of(&self, el: &TrackElement) -> Result<&Point2D, SceneError> {
        let image = self
            .images
            .get(&el.image_id)
            .ok_or(SceneError::MissingImage(el.image_id))?;
        image
            .points2d
            .get(el.point2d_idx as usize)
            .ok_or(SceneError::MissingPoint2D {
                image: el.image_id,
                point2d_idx: el.point2d_idx,
                num_points2d: image.points2d.len(),
            })
    }

    /// Only for elements already checked by `point2d_of`.
    fn point2d_mut(&mut self, el: &TrackElement) -> &mut Point2D {
        &mut self.images[&el.image_id].points2d[el.point2d_idx as usize]
    }
}

fn check_finite_point(id: Point3DId, xyz: &Vector3<f64>) -> Result<(), SceneError> {
    if xyz.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(SceneError::NonFinite {
            what: "position",
            whose: format!("point {id}"),
        })
    }
}
