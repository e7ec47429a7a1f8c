//! Builds small ONNX models for the tests: the subset of onnx.proto (ModelProto, GraphProto,
//! NodeProto, TensorProto, ValueInfoProto, AttributeProto) that a graph of standard operators with
//! constant initialisers needs, encoded with `prost`'s wire-format functions from the field
//! numbers of onnx.proto (github.com/onnx/onnx, onnx/onnx.proto, IR version 8), as prost's derive
//! would encode them (defaults left out, repeated numbers packed). The derive is not used: its
//! proc-macro turns on syn features that the main build does not have, and with them Cargo
//! rebuilds the whole dependency stack for the tests. ONNX Runtime is the judge: a model it loads
//! and runs proves the encoding.

#![allow(dead_code)]

use prost::encoding::{WireType, encode_key, encode_varint};

/// A message of the subset: its fields in protobuf wire format.
trait Encode {
    fn encode(&self, b: &mut Vec<u8>);
}

fn int(tag: u32, v: i64, b: &mut Vec<u8>) {
    if v != 0 {
        int_always(tag, v, b);
    }
}

fn int_always(tag: u32, v: i64, b: &mut Vec<u8>) {
    encode_key(tag, WireType::Varint, b);
    encode_varint(v as u64, b);
}

fn float(tag: u32, v: f32, b: &mut Vec<u8>) {
    if v != 0.0 {
        encode_key(tag, WireType::ThirtyTwoBit, b);
        b.extend(v.to_le_bytes());
    }
}

fn bytes(tag: u32, v: &[u8], b: &mut Vec<u8>) {
    encode_key(tag, WireType::LengthDelimited, b);
    encode_varint(v.len() as u64, b);
    b.extend(v);
}

fn string(tag: u32, v: &str, b: &mut Vec<u8>) {
    if !v.is_empty() {
        bytes(tag, v.as_bytes(), b);
    }
}

fn packed_ints(tag: u32, v: &[i64], b: &mut Vec<u8>) {
    if !v.is_empty() {
        let mut inner = Vec::new();
        for x in v {
            encode_varint(*x as u64, &mut inner);
        }
        bytes(tag, &inner, b);
    }
}

fn packed_floats(tag: u32, v: &[f32], b: &mut Vec<u8>) {
    if !v.is_empty() {
        let inner: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        bytes(tag, &inner, b);
    }
}

fn message<M: Encode>(tag: u32, m: &M, b: &mut Vec<u8>) {
    let mut inner = Vec::new();
    m.encode(&mut inner);
    bytes(tag, &inner, b);
}

impl Encode for ModelProto {
    fn encode(&self, b: &mut Vec<u8>) {
        int(1, self.ir_version, b);
        string(2, &self.producer_name, b);
        if let Some(g) = &self.graph {
            message(7, g, b);
        }
        for o in &self.opset_import {
            message(8, o, b);
        }
    }
}

impl Encode for OperatorSetIdProto {
    fn encode(&self, b: &mut Vec<u8>) {
        string(1, &self.domain, b);
        int(2, self.version, b);
    }
}

impl Encode for GraphProto {
    fn encode(&self, b: &mut Vec<u8>) {
        for n in &self.node {
            message(1, n, b);
        }
        string(2, &self.name, b);
        for t in &self.initializer {
            message(5, t, b);
        }
        for v in &self.input {
            message(11, v, b);
        }
        for v in &self.output {
            message(12, v, b);
        }
    }
}

impl Encode for NodeProto {
    fn encode(&self, b: &mut Vec<u8>) {
        for s in &self.input {
            bytes(1, s.as_bytes(), b);
        }
        for s in &self.output {
            bytes(2, s.as_bytes(), b);
        }
        string(3, &self.name, b);
        string(4, &self.op_type, b);
        for a in &self.attribute {
            message(5, a, b);
        }
    }
}

impl Encode for AttributeProto {
    fn encode(&self, b: &mut Vec<u8>) {
        string(1, &self.name, b);
        float(2, self.f, b);
        int(3, self.i, b);
        packed_ints(8, &self.ints, b);
        int(20, i64::from(self.r#type), b);
    }
}

impl Encode for TensorProto {
    fn encode(&self, b: &mut Vec<u8>) {
        packed_ints(1, &self.dims, b);
        int(2, i64::from(self.data_type), b);
        packed_floats(4, &self.float_data, b);
        packed_ints(7, &self.int64_data, b);
        string(8, &self.name, b);
    }
}

impl Encode for ValueInfoProto {
    fn encode(&self, b: &mut Vec<u8>) {
        string(1, &self.name, b);
        if let Some(t) = &self.r#type {
            message(2, t, b);
        }
    }
}

impl Encode for TypeProto {
    fn encode(&self, b: &mut Vec<u8>) {
        if let Some(t) = &self.tensor_type {
            message(1, t, b);
        }
    }
}

impl Encode for TypeTensor {
    fn encode(&self, b: &mut Vec<u8>) {
        int(1, i64::from(self.elem_type), b);
        if let Some(s) = &self.shape {
            message(2, s, b);
        }
    }
}

impl Encode for TensorShapeProto {
    fn encode(&self, b: &mut Vec<u8>) {
        for d in &self.dim {
            message(1, d, b);
        }
    }
}

impl Encode for Dimension {
    fn encode(&self, b: &mut Vec<u8>) {
        if let Some(v) = self.dim_value {
            int_always(1, v, b);
        }
        if let Some(s) = &self.dim_param {
            bytes(2, s.as_bytes(), b);
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelProto {
    pub ir_version: i64,
    pub producer_name: String,
    pub graph: Option<GraphProto>,
    pub opset_import: Vec<OperatorSetIdProto>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct OperatorSetIdProto {
    pub domain: String,
    pub version: i64,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraphProto {
    pub node: Vec<NodeProto>,
    pub name: String,
    pub initializer: Vec<TensorProto>,
    pub input: Vec<ValueInfoProto>,
    pub output: Vec<ValueInfoProto>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeProto {
    pub input: Vec<String>,
    pub output: Vec<String>,
    pub name: String,
    pub op_type: String,
    pub attribute: Vec<AttributeProto>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct AttributeProto {
    pub name: String,
    pub f: f32,
    pub i: i64,
    pub ints: Vec<i64>,
    /// AttributeType: FLOAT = 1, INT = 2, INTS = 7.
    pub r#type: i32,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TensorProto {
    pub dims: Vec<i64>,
    /// DataType: FLOAT = 1, INT64 = 7.
    pub data_type: i32,
    pub float_data: Vec<f32>,
    pub int64_data: Vec<i64>,
    pub name: String,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct ValueInfoProto {
    pub name: String,
    pub r#type: Option<TypeProto>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TypeProto {
    pub tensor_type: Option<TypeTensor>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TypeTensor {
    pub elem_type: i32,
    pub shape: Option<TensorShapeProto>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TensorShapeProto {
    pub dim: Vec<Dimension>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Dimension {
    pub dim_value: Option<i64>,
    pub dim_param: Option<String>,
}

pub const FLOAT: i32 = 1;
pub const INT64: i32 = 7;

/// A graph under construction: declare inputs/outputs, add constants and nodes, then `encode`.
#[derive(Default)]
pub struct Graph {
    graph: GraphProto,
    counter: usize,
}

/// A dimension for `input`/`output`: a size, or a named dynamic one.
pub enum D {
    N(i64),
    Sym(&'static str),
}

fn value_info(name: &str, elem_type: i32, dims: &[D]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| match d {
            D::N(n) => Dimension {
                dim_value: Some(*n),
                dim_param: None,
            },
            D::Sym(s) => Dimension {
                dim_value: None,
                dim_param: Some(s.to_string()),
            },
        })
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TypeTensor {
                elem_type,
                shape: Some(TensorShapeProto { dim }),
            }),
        }),
    }
}

impl Graph {
    pub fn input(&mut self, name: &str, dims: &[D]) -> String {
        self.input_typed(name, FLOAT, dims)
    }

    pub fn input_typed(&mut self, name: &str, elem_type: i32, dims: &[D]) -> String {
        self.graph.input.push(value_info(name, elem_type, dims));
        name.to_string()
    }

    pub fn output(&mut self, name: &str, dims: &[D]) {
        self.graph.output.push(value_info(name, FLOAT, dims));
    }

    fn fresh(&mut self, stem: &str) -> String {
        self.counter += 1;
        format!("{stem}_{}", self.counter)
    }

    pub fn constant(&mut self, dims: &[i64], values: Vec<f32>) -> String {
        let name = self.fresh("const");
        self.graph.initializer.push(TensorProto {
            dims: dims.to_vec(),
            data_type: FLOAT,
            float_data: values,
            name: name.clone(),
            ..Default::default()
        });
        name
    }

    pub fn constant_i64(&mut self, values: Vec<i64>) -> String {
        let name = self.fresh("const");
        self.graph.initializer.push(TensorProto {
            dims: vec![values.len() as i64],
            data_type: INT64,
            int64_data: values,
            name: name.clone(),
            ..Default::default()
        });
        name
    }

    /// Adds a node; `out` names its (single) output, or a fresh name when `None`.
    pub fn node(
        &mut self,
        op: &str,
        inputs: &[&str],
        attrs: Vec<AttributeProto>,
        out: Option<&str>,
    ) -> String {
        let output = out.map_or_else(|| self.fresh(op), str::to_string);
        let name = self.fresh(&format!("{op}_node"));
        self.graph.node.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            name,
            op_type: op.into(),
            attribute: attrs,
        });
        output
    }

    pub fn encode(self) -> Vec<u8> {
        let model = ModelProto {
            ir_version: 8,
            producer_name: "synchmr-tests".into(),
            graph: Some(GraphProto {
                name: "test".into(),
                ..self.graph
            }),
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: 17,
            }],
        };
        let mut b = Vec::new();
        model.encode(&mut b);
        b
    }
}

pub fn attr_int(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        i,
        r#type: 2,
        ..Default::default()
    }
}

pub fn attr_ints(name: &str, ints: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        ints: ints.to_vec(),
        r#type: 7,
        ..Default::default()
    }
}
