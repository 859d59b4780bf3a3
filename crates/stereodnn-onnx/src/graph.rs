//! A small builder of ONNX graphs: nodes in topological order, named values, initializers.

use crate::proto::{
    tensor_shape_proto, type_proto, AttributeProto, AttributeType, DataType, GraphProto, NodeProto,
    TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

/// A node attribute.
pub(crate) enum Attr {
    Int(i64),
    Ints(Vec<i64>),
    Float(f32),
    Str(&'static str),
}

impl Attr {
    fn into_proto(self, name: &str) -> AttributeProto {
        let mut a = AttributeProto { name: Some(name.to_string()), ..Default::default() };
        match self {
            Attr::Int(i) => {
                a.r#type = Some(AttributeType::Int as i32);
                a.i = Some(i);
            }
            Attr::Ints(v) => {
                a.r#type = Some(AttributeType::Ints as i32);
                a.ints = v;
            }
            Attr::Float(f) => {
                a.r#type = Some(AttributeType::Float as i32);
                a.f = Some(f);
            }
            Attr::Str(s) => {
                a.r#type = Some(AttributeType::String as i32);
                a.s = Some(s.as_bytes().to_vec());
            }
        }
        a
    }
}

/// A float32 tensor type `[dims]` for graph inputs and outputs.
pub(crate) fn value_info(name: &str, dims: &[usize], doc: &str) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|&d| tensor_shape_proto::Dimension {
            value: Some(tensor_shape_proto::dimension::Value::DimValue(d as i64)),
            denotation: None,
        })
        .collect();
    ValueInfoProto {
        name: Some(name.to_string()),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: Some(DataType::Float as i32),
                shape: Some(TensorShapeProto { dim }),
            })),
            denotation: None,
        }),
        doc_string: Some(doc.to_string()),
    }
}

/// Accumulates nodes and initializers; every value gets a unique name.
#[derive(Default)]
pub(crate) struct GraphBuilder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    next_id: usize,
}

impl GraphBuilder {
    fn fresh(&mut self, hint: &str) -> String {
        self.next_id += 1;
        format!("{hint}_{}", self.next_id)
    }

    /// Adds a node with one output named after `hint`; returns the output's name.
    pub(crate) fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<(&str, Attr)>, hint: &str) -> String {
        let output = self.fresh(hint);
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            name: Some(format!("{op}_{output}")),
            op_type: Some(op.to_string()),
            domain: None,
            attribute: attrs.into_iter().map(|(n, a)| a.into_proto(n)).collect(),
            doc_string: None,
        });
        output
    }

    /// Renames the output of the last node (which must have produced `current`) to `name`.
    pub(crate) fn rename_last_output(&mut self, current: &str, name: &str) -> bool {
        match self.nodes.last_mut() {
            Some(node) if node.output.first().map(String::as_str) == Some(current) => {
                node.output[0] = name.to_string();
                true
            }
            _ => false,
        }
    }

    /// A float32 initializer; returns its name.
    pub(crate) fn f32_const(&mut self, name: &str, dims: &[usize], values: &[f32]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), values.len());
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: Some(DataType::Float as i32),
            name: Some(name.to_string()),
            raw_data: Some(values.iter().flat_map(|v| v.to_le_bytes()).collect()),
            ..Default::default()
        });
        name.to_string()
    }

    /// A 1-D int64 initializer with a fresh name; returns its name.
    pub(crate) fn i64_const(&mut self, hint: &str, values: &[i64]) -> String {
        let name = self.fresh(hint);
        self.initializers.push(TensorProto {
            dims: vec![values.len() as i64],
            data_type: Some(DataType::Int64 as i32),
            name: Some(name.clone()),
            raw_data: Some(values.iter().flat_map(|v| v.to_le_bytes()).collect()),
            ..Default::default()
        });
        name
    }

    /// `Slice(x, starts, ends, axes)`.
    pub(crate) fn slice(
        &mut self,
        x: &str,
        starts: &[i64],
        ends: &[i64],
        axes: &[i64],
        hint: &str,
    ) -> String {
        let s = self.i64_const("starts", starts);
        let e = self.i64_const("ends", ends);
        let a = self.i64_const("axes", axes);
        self.node("Slice", &[x, &s, &e, &a], vec![], hint)
    }

    /// `Elu(x)` with α = 1.
    pub(crate) fn elu(&mut self, x: &str) -> String {
        self.node("Elu", &[x], vec![("alpha", Attr::Float(1.0))], "elu")
    }

    /// The finished graph.
    pub(crate) fn finish(
        self,
        name: &str,
        inputs: Vec<ValueInfoProto>,
        outputs: Vec<ValueInfoProto>,
    ) -> GraphProto {
        GraphProto {
            node: self.nodes,
            name: Some(name.to_string()),
            initializer: self.initializers,
            doc_string: None,
            input: inputs,
            output: outputs,
            value_info: Vec::new(),
        }
    }
}
