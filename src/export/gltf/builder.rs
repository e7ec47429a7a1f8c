//! The glTF document's one binary buffer and the views and accessors into it, with the min/max
//! bounds glTF-Validator asks of positions.

use std::collections::BTreeMap;

use glam::Vec3;
use gltf_json as json;
use json::validation::{Checked::Valid, USize64};
use json::{Index, accessor, buffer, mesh};

/// One binary buffer and the views and accessors into it.
pub(super) struct Builder {
    pub(super) root: json::Root,
    pub(super) bin: Vec<u8>,
}

#[derive(Clone, Copy)]
pub(super) enum Kind {
    Vertex,
    Index,
    Other,
}

impl Builder {
    pub(super) fn view(
        &mut self,
        bytes: &[u8],
        kind: Kind,
        stride: Option<usize>,
    ) -> Index<buffer::View> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(buffer::View {
            buffer: Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: stride.map(buffer::Stride),
            name: None,
            target: match kind {
                Kind::Vertex => Some(Valid(buffer::Target::ArrayBuffer)),
                Kind::Index => Some(Valid(buffer::Target::ElementArrayBuffer)),
                Kind::Other => None,
            },
            extensions: None,
            extras: Default::default(),
        })
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn accessor(
        &mut self,
        bytes: &[u8],
        count: usize,
        component: accessor::ComponentType,
        type_: accessor::Type,
        kind: Kind,
        normalized: bool,
        bounds: Option<(Vec<f32>, Vec<f32>)>,
    ) -> Index<accessor::Accessor> {
        // Vertex attributes of 1- and 2-byte components need a stride that is a multiple of 4.
        let stride = match kind {
            Kind::Vertex => Some(bytes.len() / count.max(1)).filter(|s| s % 4 == 0),
            _ => None,
        };
        let view = self.view(bytes, kind, stride);
        let (min, max) = match bounds {
            Some((lo, hi)) => (Some(json::Value::from(lo)), Some(json::Value::from(hi))),
            None => (None, None),
        };
        self.root.push(accessor::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Valid(accessor::GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(type_),
            min,
            max,
            name: None,
            normalized,
            sparse: None,
        })
    }

    pub(super) fn vec3s(
        &mut self,
        v: &[Vec3],
        kind: Kind,
        bounds: bool,
    ) -> Index<accessor::Accessor> {
        let b = bounds.then(|| {
            let lo = v
                .iter()
                .copied()
                .fold(Vec3::splat(f32::INFINITY), Vec3::min);
            let hi = v
                .iter()
                .copied()
                .fold(Vec3::splat(f32::NEG_INFINITY), Vec3::max);
            (lo.to_array().to_vec(), hi.to_array().to_vec())
        });
        self.accessor(
            bytemuck::cast_slice(v),
            v.len(),
            accessor::ComponentType::F32,
            accessor::Type::Vec3,
            kind,
            false,
            b,
        )
    }

    pub(super) fn vec4s(&mut self, v: &[[f32; 4]], kind: Kind) -> Index<accessor::Accessor> {
        self.accessor(
            bytemuck::cast_slice(v),
            v.len(),
            accessor::ComponentType::F32,
            accessor::Type::Vec4,
            kind,
            false,
            None,
        )
    }

    pub(super) fn times(&mut self, t: &[f32]) -> Index<accessor::Accessor> {
        let lo = t.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = t.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        self.accessor(
            bytemuck::cast_slice(t),
            t.len(),
            accessor::ComponentType::F32,
            accessor::Type::Scalar,
            Kind::Other,
            false,
            Some((vec![lo], vec![hi])),
        )
    }

    pub(super) fn material(
        &mut self,
        name: &str,
        rgb: [f32; 3],
        roughness: f32,
    ) -> Index<json::Material> {
        let mut m = json::Material {
            name: Some(name.into()),
            ..Default::default()
        };
        m.pbr_metallic_roughness.base_color_factor =
            json::material::PbrBaseColorFactor([rgb[0], rgb[1], rgb[2], 1.0]);
        m.pbr_metallic_roughness.metallic_factor = json::material::StrengthFactor(0.0);
        m.pbr_metallic_roughness.roughness_factor = json::material::StrengthFactor(roughness);
        self.root.push(m)
    }

    pub(super) fn mesh(
        &mut self,
        name: &str,
        attributes: Vec<(mesh::Semantic, Index<accessor::Accessor>)>,
        indices: Option<Index<accessor::Accessor>>,
        mode: mesh::Mode,
        material: Option<Index<json::Material>>,
    ) -> Index<json::Mesh> {
        let primitive = mesh::Primitive {
            attributes: attributes
                .into_iter()
                .map(|(s, a)| (Valid(s), a))
                .collect::<BTreeMap<_, _>>(),
            extensions: None,
            extras: Default::default(),
            indices,
            material,
            mode: Valid(mode),
            targets: None,
        };
        self.root.push(json::Mesh {
            extensions: None,
            extras: Default::default(),
            name: Some(name.into()),
            primitives: vec![primitive],
            weights: None,
        })
    }

    pub(super) fn node(&mut self, node: json::Node) -> Index<json::Node> {
        self.root.push(node)
    }
}
