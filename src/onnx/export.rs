//! Writes a multilayer perceptron as an ONNX model: one `Gemm` (with `transB = 1`, the layout
//! of `y = x W^T + b`) per layer and a `Relu` after every hidden layer, float32, with a dynamic
//! batch dimension.

use onnx_protobuf::{
    AttributeProto, GraphProto, Message, ModelProto, NodeProto, OperatorSetIdProto, TensorProto, TensorShapeProto,
    TypeProto, ValueInfoProto, attribute_proto, tensor_proto, tensor_shape_proto, type_proto,
};
use protobuf::{EnumOrUnknown, MessageField};

/// What follows a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// Nothing (the output layer).
    Identity,
    /// `max(x, 0)`.
    Relu,
}

/// One dense layer `y = act(x W^T + b)`.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseLayer {
    /// Weights, `outputs x inputs`, row-major.
    pub weight: Vec<f32>,
    /// Bias, `outputs`.
    pub bias: Vec<f32>,
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// Activation after the layer.
    pub activation: Activation,
}

/// ONNX IR version written (understood by ONNX Runtime 1.14 and later).
const IR_VERSION: i64 = 8;
/// Default-domain opset written.
const OPSET: i64 = 13;

fn tensor_type(dims: &[Option<i64>], batch: &str) -> MessageField<TypeProto> {
    let mut shape = TensorShapeProto::new();
    for d in dims {
        let mut dim = tensor_shape_proto::Dimension::new();
        dim.value = Some(match d {
            Some(n) => tensor_shape_proto::dimension::Value::DimValue(*n),
            None => tensor_shape_proto::dimension::Value::DimParam(batch.to_owned()),
        });
        shape.dim.push(dim);
    }
    let mut tensor = type_proto::Tensor::new();
    tensor.elem_type = tensor_proto::DataType::FLOAT as i32;
    tensor.shape = MessageField::some(shape);
    let mut t = TypeProto::new();
    t.value = Some(type_proto::Value::TensorType(tensor));
    MessageField::some(t)
}

pub(crate) fn value_info(name: &str, width: usize) -> ValueInfoProto {
    let mut v = ValueInfoProto::new();
    v.name = name.to_owned();
    v.type_ = tensor_type(&[None, Some(width as i64)], "batch");
    v
}

fn initializer(name: &str, dims: &[i64], data: &[f32]) -> TensorProto {
    let mut t = TensorProto::new();
    t.name = name.to_owned();
    t.dims = dims.to_vec();
    t.data_type = tensor_proto::DataType::FLOAT as i32;
    t.float_data = data.to_vec();
    t
}

fn node(op: &str, inputs: &[&str], output: &str) -> NodeProto {
    let mut n = NodeProto::new();
    n.op_type = op.to_owned();
    n.name = output.to_owned();
    n.input = inputs.iter().map(|s| s.to_string()).collect();
    n.output = vec![output.to_owned()];
    n
}

/// The serialised ONNX model of `layers`, input `input` `[batch, in]`, output `output`
/// `[batch, out]`. Panics if consecutive layer widths disagree (a programming error).
pub fn export_mlp(layers: &[DenseLayer], input: &str, output: &str, producer: &str) -> Vec<u8> {
    assert!(!layers.is_empty(), "an MLP has at least one layer");
    let mut graph = GraphProto::new();
    graph.name = producer.to_owned();
    graph.input.push(value_info(input, layers[0].inputs));
    let mut current = input.to_owned();
    for (i, layer) in layers.iter().enumerate() {
        assert_eq!(layer.weight.len(), layer.inputs * layer.outputs, "layer {i} weight size");
        assert_eq!(layer.bias.len(), layer.outputs, "layer {i} bias size");
        if i > 0 {
            assert_eq!(layers[i - 1].outputs, layer.inputs, "layer {i} input width");
        }
        let (w, b) = (format!("layer{i}.weight"), format!("layer{i}.bias"));
        graph.initializer.push(initializer(&w, &[layer.outputs as i64, layer.inputs as i64], &layer.weight));
        graph.initializer.push(initializer(&b, &[layer.outputs as i64], &layer.bias));
        let last = i + 1 == layers.len();
        let gemm_out =
            if last && layer.activation == Activation::Identity { output.to_owned() } else { format!("layer{i}.gemm") };
        let mut gemm = node("Gemm", &[&current, &w, &b], &gemm_out);
        let mut trans_b = AttributeProto::new();
        trans_b.name = "transB".into();
        trans_b.type_ = EnumOrUnknown::new(attribute_proto::AttributeType::INT);
        trans_b.i = 1;
        gemm.attribute.push(trans_b);
        graph.node.push(gemm);
        current = gemm_out;
        if layer.activation == Activation::Relu {
            let relu_out = if last { output.to_owned() } else { format!("layer{i}.relu") };
            graph.node.push(node("Relu", &[&current], &relu_out));
            current = relu_out;
        }
    }
    graph.output.push(value_info(output, layers[layers.len() - 1].outputs));
    let mut model = ModelProto::new();
    model.ir_version = IR_VERSION;
    model.producer_name = producer.to_owned();
    model.producer_version = env!("CARGO_PKG_VERSION").to_owned();
    let mut opset = OperatorSetIdProto::new();
    opset.domain = String::new();
    opset.version = OPSET;
    model.opset_import.push(opset);
    model.graph = MessageField::some(graph);
    model.write_to_bytes().expect("an in-memory ONNX model always serialises")
}

/// The layers of an MLP as [`export_mlp`] writes it (`Gemm` with `transB = 1`, each maybe
/// followed by `Relu`), read back from its bytes: what lets the project's own networks run on
/// the same bits on every CPU (`nn::Mlp`), where ONNX Runtime's kernels depend on the CPU.
/// An error says where the model departs from that form.
pub fn read_mlp(bytes: &[u8]) -> Result<Vec<DenseLayer>, String> {
    let model = ModelProto::parse_from_bytes(bytes).map_err(|e| format!("not an ONNX model: {e}"))?;
    let graph = model.graph.as_ref().ok_or("no graph")?;
    let weights: std::collections::HashMap<&str, &TensorProto> =
        graph.initializer.iter().map(|t| (t.name.as_str(), t)).collect();
    let values = |name: &str| -> Result<(Vec<i64>, Vec<f32>), String> {
        let t = weights.get(name).ok_or_else(|| format!("`{name}` is not an initializer"))?;
        let data = if t.raw_data.is_empty() {
            t.float_data.clone()
        } else {
            t.raw_data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
        };
        Ok((t.dims.clone(), data))
    };
    let mut layers: Vec<DenseLayer> = Vec::new();
    for node in &graph.node {
        match node.op_type.as_str() {
            "Gemm" => {
                let trans_b = node.attribute.iter().any(|a| a.name == "transB" && a.i == 1);
                let (Some(w), Some(b)) = (node.input.get(1), node.input.get(2)) else {
                    return Err("a Gemm without weights and bias".into());
                };
                let ((wd, weight), (_, bias)) = (values(w)?, values(b)?);
                let [outputs, inputs] = wd[..] else { return Err(format!("weights of dimensions {wd:?}")) };
                let (outputs, inputs) = (outputs as usize, inputs as usize);
                if !trans_b || weight.len() != outputs * inputs || bias.len() != outputs {
                    return Err("a Gemm not of the form y = x W^T + b".into());
                }
                layers.push(DenseLayer { weight, bias, inputs, outputs, activation: Activation::Identity });
            }
            "Relu" => match layers.last_mut() {
                Some(l) if l.activation == Activation::Identity => l.activation = Activation::Relu,
                _ => return Err("a Relu not after a Gemm".into()),
            },
            other => return Err(format!("operator {other}, not of an MLP as this project writes it")),
        }
    }
    if layers.is_empty() || layers.windows(2).any(|w| w[0].outputs != w[1].inputs) {
        return Err("layers that do not chain".into());
    }
    Ok(layers)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exported_mlp_reads_back_as_its_layers() {
        let layer = |inputs: usize, outputs: usize, activation| DenseLayer {
            weight: (0..inputs * outputs).map(|k| k as f32 * 0.5 - 3.0).collect(),
            bias: (0..outputs).map(|k| k as f32).collect(),
            inputs,
            outputs,
            activation,
        };
        let layers = vec![layer(3, 4, Activation::Relu), layer(4, 2, Activation::Identity)];
        assert_eq!(read_mlp(&export_mlp(&layers, "x", "y", "test")).unwrap(), layers);
        assert!(read_mlp(b"junk").is_err());
    }
}
