//! What a user's ONNX model may hold before ONNX Runtime ever sees it (docs/security.md):
//! a plain multilayer perceptron, read from the protobuf alone.
//!
//! - **Operators**: the default domain only (`""` or `ai.onnx`) at opsets
//!   [`OPSETS`], and only [`OPERATORS`]: what an MLP needs (`Gemm`, `MatMul`, the
//!   elementwise `Add`, `Sub`, `Mul`, `Div` and the activations). The project's own export
//!   writes `Gemm` and `Relu` at opset 13; the Python package's round trip (onnx's helper)
//!   writes `Gemm` at opset 17; `torch.onnx.export` of a `Sequential` of `Linear` and
//!   `ReLU` writes `Gemm` and `Relu`. No control flow (`Loop`, `If`, `Scan`), nothing that
//!   sizes a tensor from data (`Tile`, `Expand`, `Reshape`, `ConstantOfShape`), no model
//!   functions, no subgraphs, no training information.
//! - **Data**: every initializer is float32 held in the file; external data (a path ONNX
//!   Runtime would open relative to the server's working directory) is refused, as are
//!   sparse initializers and fields this reader does not know (which a newer reader might).
//! - **Shapes**: inferred statically from the one input `[batch, inputs]`: every tensor is
//!   `[batch, n]` with `n` fixed by the weights, and the first output is `[batch, outputs]`.
//!   So what a run costs is bounded by the weights and the batch.

use std::collections::HashMap;

use onnx_protobuf::{
    AttributeProto, GraphProto, Message, ModelProto, NodeProto, TensorProto, ValueInfoProto, tensor_proto,
};

/// Default-domain opsets accepted.
pub const OPSETS: std::ops::RangeInclusive<i64> = 7..=22;

/// IR versions accepted.
pub const IR_VERSIONS: std::ops::RangeInclusive<i64> = 3..=11;

/// The most weights (initializer values) a model may hold: the trained policies hold about
/// 22 000; this bounds what one row costs to run.
pub const MAX_WEIGHTS: u64 = 1 << 22;

/// The most nodes a graph may hold.
pub const MAX_NODES: usize = 1024;

/// The widest tensor a model may compute, per row [values]: with the batch, what a run may
/// allocate.
pub const MAX_WIDTH: i64 = 1 << 16;

/// At most 100 characters of a name from the model, for messages.
fn cut(name: &str) -> String {
    let mut out: String = name.chars().take(100).collect();
    if out.len() < name.len() {
        out.push_str("...");
    }
    out
}

/// Operators accepted, with the attributes each may carry.
pub const OPERATORS: &[(&str, &[&str])] = &[
    ("Gemm", &["alpha", "beta", "transA", "transB"]),
    ("MatMul", &[]),
    ("Add", &[]),
    ("Sub", &[]),
    ("Mul", &[]),
    ("Div", &[]),
    ("Relu", &[]),
    ("LeakyRelu", &["alpha"]),
    ("Elu", &["alpha"]),
    ("Tanh", &[]),
    ("Sigmoid", &[]),
    ("Softplus", &[]),
    ("Identity", &[]),
    ("Neg", &[]),
];

/// A tensor's static shape: a free batch and fixed widths.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Shape {
    /// `[batch, n]`: an activation.
    Batch(i64),
    /// Fixed dimensions: an initializer.
    Fixed(Vec<i64>),
}

fn unknown_fields(m: &impl Message) -> bool {
    m.special_fields().unknown_fields().iter().next().is_some()
}

/// Checks `bytes` as a policy of the contract `input` `[batch, inputs]` -> first output
/// `[batch, outputs]`, float32; the error says what the model holds that is refused.
pub fn check_mlp(bytes: &[u8], input: &str, inputs: usize, outputs: usize) -> Result<(), String> {
    let model = ModelProto::parse_from_bytes(bytes).map_err(|e| format!("not an ONNX model: {e}"))?;
    check_header(&model)?;
    let graph = model.graph.as_ref().ok_or("the model has no graph")?;
    let shapes = graph_shapes(graph, input, inputs)?;
    let first = graph.output.first().ok_or("the graph has no output")?;
    match shapes.get(first.name.as_str()) {
        Some(Shape::Batch(n)) if *n == outputs as i64 => Ok(()),
        Some(Shape::Batch(n)) => {
            Err(format!("output `{}` has shape [batch, {n}]; the contract is [batch, {outputs}]", cut(&first.name)))
        }
        Some(Shape::Fixed(d)) => {
            Err(format!("output `{}` has the fixed shape {d:?}; the contract is [batch, {outputs}]", cut(&first.name)))
        }
        None => Err(format!("output `{}` is not computed by any node", cut(&first.name))),
    }
}

/// What the model says of itself around its graph: known fields, its IR version and opset,
/// no local functions and no training information.
fn check_header(model: &ModelProto) -> Result<(), String> {
    if unknown_fields(model) {
        return Err("the model holds fields this reader does not know".into());
    }
    if !IR_VERSIONS.contains(&model.ir_version) {
        return Err(format!(
            "IR version {} is not accepted ({} to {})",
            model.ir_version,
            IR_VERSIONS.start(),
            IR_VERSIONS.end()
        ));
    }
    let mut default_opset = None;
    for o in &model.opset_import {
        if unknown_fields(o) || !matches!(o.domain.as_str(), "" | "ai.onnx") {
            return Err(format!("operator domain `{}` is not accepted (only the default domain)", cut(&o.domain)));
        }
        if default_opset.replace(o.version).is_some() {
            return Err("the default domain's opset is imported twice".into());
        }
    }
    match default_opset {
        Some(v) if OPSETS.contains(&v) => {}
        Some(v) => return Err(format!("opset {v} is not accepted ({} to {})", OPSETS.start(), OPSETS.end())),
        None => return Err("the model imports no opset".into()),
    }
    if !model.functions.is_empty() {
        return Err("model-local functions are not accepted".into());
    }
    if !model.training_info.is_empty() {
        return Err("training information is not accepted".into());
    }
    Ok(())
}

/// The shape of every tensor of `graph`, its one input `input` taken as `[batch, inputs]`,
/// each node checked on the way (its operator, its inputs' shapes, its one output).
fn graph_shapes<'g>(graph: &'g GraphProto, input: &'g str, inputs: usize) -> Result<HashMap<&'g str, Shape>, String> {
    if unknown_fields(graph) {
        return Err("the graph holds fields this reader does not know".into());
    }
    if !graph.sparse_initializer.is_empty() {
        return Err("sparse initializers are not accepted".into());
    }
    if graph.node.len() > MAX_NODES {
        return Err(format!("it has {} nodes; at most {MAX_NODES} are accepted", graph.node.len()));
    }
    if graph
        .input
        .iter()
        .chain(&graph.output)
        .chain(&graph.value_info)
        .any(|v| unknown_fields(v) || v.type_.as_ref().is_some_and(unknown_fields))
    {
        return Err("a graph input, output or value info holds fields this reader does not know".into());
    }
    let mut shapes: HashMap<&str, Shape> = HashMap::new();
    let mut weights = 0u64;
    for t in &graph.initializer {
        let dims = checked_initializer(t)?;
        weights += dims.iter().product::<i64>().max(0) as u64;
        shapes.insert(&t.name, Shape::Fixed(dims));
    }
    if weights > MAX_WEIGHTS {
        return Err(format!("it holds {weights} weights; at most {MAX_WEIGHTS} are accepted"));
    }
    let given: Vec<&ValueInfoProto> = graph.input.iter().filter(|i| !shapes.contains_key(i.name.as_str())).collect();
    let names: Vec<&str> = given.iter().map(|i| i.name.as_str()).collect();
    let [declared] = given[..] else {
        let names: Vec<String> = names.iter().take(8).map(|n| cut(n)).collect();
        return Err(format!("it has {} inputs ({names:?}); the contract is one, `{input}`", given.len()));
    };
    if declared.name != input {
        return Err(format!("its input is named `{}`; the contract names it `{input}`", cut(&declared.name)));
    }
    check_input_type(declared, inputs)?;
    shapes.insert(input, Shape::Batch(inputs as i64));
    for (k, node) in graph.node.iter().enumerate() {
        let out = node_shape(node, &shapes).map_err(|e| {
            let name = if node.name.is_empty() { format!("node {k}") } else { format!("node `{}`", cut(&node.name)) };
            format!("{name} ({}): {e}", cut(&node.op_type))
        })?;
        if let Shape::Batch(n) = out
            && n > MAX_WIDTH
        {
            return Err(format!("node {k} computes [batch, {n}]; at most {MAX_WIDTH} values per row are accepted"));
        }
        let [output] = node.output.as_slice() else {
            return Err(format!(
                "node {k} ({}) has {} outputs; one is accepted",
                cut(&node.op_type),
                node.output.len()
            ));
        };
        if shapes.insert(output, out).is_some() {
            return Err(format!("tensor `{}` is written twice", cut(output)));
        }
    }
    Ok(shapes)
}

/// The declared type of the input: float32 `[batch, inputs]` with a free batch.
fn check_input_type(v: &ValueInfoProto, inputs: usize) -> Result<(), String> {
    use onnx_protobuf::tensor_shape_proto::dimension::Value as Dim;
    use onnx_protobuf::type_proto::Value as Type;
    let name = &cut(&v.name);
    let Some(Type::TensorType(t)) = v.type_.as_ref().and_then(|t| t.value.as_ref()) else {
        return Err(format!("input `{name}` is not a tensor"));
    };
    if t.elem_type != tensor_proto::DataType::FLOAT as i32 {
        return Err(format!("input `{name}` is not a tensor of float32"));
    }
    let dims: Vec<Option<i64>> = t
        .shape
        .as_ref()
        .map(|s| s.dim.iter().map(|d| if let Some(Dim::DimValue(n)) = d.value { Some(n) } else { None }).collect())
        .unwrap_or_default();
    let shown: Vec<String> = dims.iter().map(|d| d.map_or_else(|| "batch".into(), |n| n.to_string())).collect();
    match dims[..] {
        [None, Some(n)] if n == inputs as i64 => Ok(()),
        [Some(b), Some(n)] if n == inputs as i64 => {
            Err(format!("input `{name}` has a fixed batch of {b}; export it with a free (symbolic) batch dimension"))
        }
        _ => Err(format!("input `{name}` has shape [{}]; the contract is [batch, {inputs}]", shown.join(", "))),
    }
}

/// An initializer's dimensions, if it is float32 held in the file, whole.
fn checked_initializer(t: &TensorProto) -> Result<Vec<i64>, String> {
    let name = &cut(&t.name);
    if unknown_fields(t) {
        return Err(format!("initializer `{name}` holds fields this reader does not know"));
    }
    if !t.external_data.is_empty() || t.data_location.value() == tensor_proto::DataLocation::EXTERNAL as i32 {
        return Err(format!("initializer `{name}` keeps its data in an external file; external data is not accepted"));
    }
    if t.segment.is_some() {
        return Err(format!("initializer `{name}` is segmented; segments are not accepted"));
    }
    if t.data_type != tensor_proto::DataType::FLOAT as i32 {
        return Err(format!("initializer `{name}` is not float32"));
    }
    if t.dims.iter().any(|d| *d < 0) || t.dims.len() > 2 {
        return Err(format!("initializer `{name}` has dimensions {:?}; at most two, each >= 0", t.dims));
    }
    let count = t.dims.iter().try_fold(1i64, |n, d| n.checked_mul(*d)).ok_or("dimensions overflow")?;
    let held = if t.raw_data.is_empty() { t.float_data.len() as i64 } else { t.raw_data.len() as i64 / 4 };
    if held != count || (!t.raw_data.is_empty() && (!t.raw_data.len().is_multiple_of(4) || !t.float_data.is_empty())) {
        return Err(format!("initializer `{name}` holds {held} values for dimensions {:?}", t.dims));
    }
    Ok(t.dims.clone())
}

fn attribute_allowed(node: &NodeProto, a: &AttributeProto, allowed: &[&str]) -> Result<(), String> {
    use onnx_protobuf::attribute_proto::AttributeType;
    if unknown_fields(a) || !allowed.contains(&a.name.as_str()) || !a.ref_attr_name.is_empty() {
        return Err(format!("attribute `{}` is not accepted for {}", cut(&a.name), cut(&node.op_type)));
    }
    // A number, and nothing else in the attribute: no tensor, graph or string beside it.
    let payload = !a.s.is_empty()
        || a.t.is_some()
        || a.g.is_some()
        || a.sparse_tensor.is_some()
        || a.tp.is_some()
        || !a.floats.is_empty()
        || !a.ints.is_empty()
        || !a.strings.is_empty()
        || !a.tensors.is_empty()
        || !a.graphs.is_empty()
        || !a.sparse_tensors.is_empty()
        || !a.type_protos.is_empty();
    match a.type_.enum_value() {
        Ok(AttributeType::FLOAT | AttributeType::INT) if !payload => Ok(()),
        _ => Err(format!("attribute `{}` must be a number alone", cut(&a.name))),
    }
}

/// The output shape of `node` from its inputs' shapes.
fn node_shape(node: &NodeProto, shapes: &HashMap<&str, Shape>) -> Result<Shape, String> {
    if unknown_fields(node) || !matches!(node.domain.as_str(), "" | "ai.onnx") || !node.overload.is_empty() {
        return Err("not an operator of the default domain".into());
    }
    let allowed =
        OPERATORS.iter().find(|(op, _)| *op == node.op_type).map(|(_, attributes)| *attributes).ok_or_else(|| {
            format!("operator {} is not accepted (accepted: {})", cut(&node.op_type), operator_names())
        })?;
    for a in &node.attribute {
        attribute_allowed(node, a, allowed)?;
    }
    let int = |name: &str| node.attribute.iter().find(|a| a.name == name).map_or(0, |a| a.i);
    let input = |k: usize| -> Result<Option<&Shape>, String> {
        match node.input.get(k).map(String::as_str) {
            None | Some("") => Ok(None),
            Some(n) => shapes.get(n).map(Some).ok_or_else(|| format!("input `{}` is not computed before it", cut(n))),
        }
    };
    let need = |k: usize| input(k)?.ok_or_else(|| format!("input {k} is missing"));
    if node.input.len() > 3 {
        return Err(format!("{} inputs", node.input.len()));
    }
    let widths = |shape: &Shape| match shape {
        Shape::Fixed(d) => Some(d.clone()),
        Shape::Batch(_) => None,
    };
    match node.op_type.as_str() {
        "Gemm" => {
            let Shape::Batch(k) = need(0)? else { return Err("A must be [batch, n]".into()) };
            if int("transA") != 0 {
                return Err("transA = 1 is not accepted".into());
            }
            let b = widths(need(1)?).ok_or("B must be an initializer")?;
            let [r, c] = b[..] else { return Err(format!("B has dimensions {b:?}; two are needed")) };
            let (inner, n) = if int("transB") != 0 { (c, r) } else { (r, c) };
            if inner != *k {
                return Err(format!("A is [batch, {k}] and B {b:?}: the inner widths differ"));
            }
            if let Some(c) = input(2)? {
                broadcast_row(c, n)?;
            }
            Ok(Shape::Batch(n))
        }
        "MatMul" => {
            let Shape::Batch(k) = need(0)? else { return Err("A must be [batch, n]".into()) };
            let b = widths(need(1)?).ok_or("B must be an initializer")?;
            match b[..] {
                [r, n] if r == *k => Ok(Shape::Batch(n)),
                _ => Err(format!("A is [batch, {k}] and B {b:?}: the inner widths differ")),
            }
        }
        "Add" | "Sub" | "Mul" | "Div" => match (need(0)?, need(1)?) {
            (Shape::Batch(a), Shape::Batch(b)) if a == b => Ok(Shape::Batch(*a)),
            (Shape::Batch(n), other) | (other, Shape::Batch(n)) => broadcast_row(other, *n).map(|()| Shape::Batch(*n)),
            _ => Err("one operand must be [batch, n]".into()),
        },
        _ => {
            if node.input.len() != 1 {
                return Err(format!("{} inputs; one is accepted", node.input.len()));
            }
            match need(0)? {
                Shape::Batch(n) => Ok(Shape::Batch(*n)),
                Shape::Fixed(_) => Err("the input must be [batch, n]".into()),
            }
        }
    }
}

/// Checks that `shape` broadcasts onto `[batch, n]` as a row (`[]`, `[1]`, `[n]`, `[1, n]`, `[1, 1]`).
fn broadcast_row(shape: &Shape, n: i64) -> Result<(), String> {
    match shape {
        Shape::Fixed(d) if matches!(d[..], [] | [1] | [1, 1]) || d[..] == [n] || d[..] == [1, n] => Ok(()),
        Shape::Fixed(d) => Err(format!("an operand of dimensions {d:?} does not broadcast onto [batch, {n}]")),
        Shape::Batch(m) => Err(format!("[batch, {m}] and [batch, {n}] differ")),
    }
}

fn operator_names() -> String {
    OPERATORS.iter().map(|(op, _)| *op).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use onnx_protobuf::{AttributeProto, StringStringEntryProto, attribute_proto};
    use protobuf::EnumOrUnknown;

    use super::*;
    use crate::onnx::{Activation, DenseLayer, export_mlp};

    fn mlp(widths: &[usize]) -> Vec<u8> {
        let layers: Vec<DenseLayer> = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| DenseLayer {
                weight: vec![0.01; w[0] * w[1]],
                bias: vec![0.0; w[1]],
                inputs: w[0],
                outputs: w[1],
                activation: if i + 2 == widths.len() { Activation::Identity } else { Activation::Relu },
            })
            .collect();
        export_mlp(&layers, "observation", "scores", "test")
    }

    fn edited(bytes: &[u8], edit: impl FnOnce(&mut ModelProto)) -> Vec<u8> {
        let mut m = ModelProto::parse_from_bytes(bytes).unwrap();
        edit(&mut m);
        m.write_to_bytes().unwrap()
    }

    #[test]
    fn the_projects_own_exports_pass_and_their_shapes_are_checked() {
        assert_eq!(check_mlp(&mlp(&[7, 128, 128, 35]), "observation", 7, 35), Ok(()));
        let narrow = check_mlp(&mlp(&[5, 16, 35]), "observation", 7, 35).unwrap_err();
        assert!(narrow.contains("input `observation` has shape [batch, 5]"), "{narrow}");
        // Declared right but computed wrong: the weights do not fit the input.
        let lying = edited(&mlp(&[5, 16, 35]), |m| {
            let input = &mut m.graph.as_mut().unwrap().input[0];
            *input = crate::onnx::export::value_info("observation", 7);
        });
        let e = check_mlp(&lying, "observation", 7, 35).unwrap_err();
        assert!(e.contains("inner widths differ"), "{e}");
        let few = check_mlp(&mlp(&[7, 16, 30]), "observation", 7, 35).unwrap_err();
        assert!(few.contains("has shape [batch, 30]"), "{few}");
        assert!(check_mlp(b"not a model", "observation", 7, 35).unwrap_err().contains("not an ONNX model"));
    }

    #[test]
    fn external_data_control_flow_and_data_sized_tensors_are_refused() {
        let good = mlp(&[7, 8, 35]);
        let external = edited(&good, |m| {
            let t = &mut m.graph.as_mut().unwrap().initializer[0];
            t.float_data.clear();
            t.data_location = EnumOrUnknown::new(tensor_proto::DataLocation::EXTERNAL);
            let mut e = StringStringEntryProto::new();
            (e.key, e.value) = ("location".into(), "config/default.toml".into());
            t.external_data.push(e);
        });
        assert!(check_mlp(&external, "observation", 7, 35).unwrap_err().contains("external"), "external data");
        for op in ["Loop", "Tile", "If", "Expand", "Reshape"] {
            let bytes = edited(&good, |m| m.graph.as_mut().unwrap().node[1].op_type = op.into());
            let e = check_mlp(&bytes, "observation", 7, 35).unwrap_err();
            assert!(e.contains(&format!("operator {op} is not accepted")), "{op}: {e}");
        }
        // A subgraph hidden in an attribute, even of an accepted operator.
        let subgraph = edited(&good, |m| {
            let mut a = AttributeProto::new();
            a.name = "body".into();
            a.type_ = EnumOrUnknown::new(attribute_proto::AttributeType::GRAPH);
            a.g = protobuf::MessageField::some(m.graph.as_ref().unwrap().clone());
            m.graph.as_mut().unwrap().node[1].attribute.push(a);
        });
        assert!(check_mlp(&subgraph, "observation", 7, 35).unwrap_err().contains("attribute `body`"));
        let custom = edited(&good, |m| m.graph.as_mut().unwrap().node[0].domain = "com.microsoft".into());
        assert!(check_mlp(&custom, "observation", 7, 35).unwrap_err().contains("default domain"));
        let old = edited(&good, |m| m.opset_import[0].version = 1);
        assert!(check_mlp(&old, "observation", 7, 35).unwrap_err().contains("opset 1"));
        let unknown = edited(&good, |m| m.graph.as_mut().unwrap().mut_unknown_fields().add_varint(999, 1));
        assert!(check_mlp(&unknown, "observation", 7, 35).unwrap_err().contains("does not know"));
        let wide = check_mlp(&mlp(&[7, 70_000, 35]), "observation", 7, 35).unwrap_err();
        assert!(wide.contains("computes [batch, 70000]"), "{wide}");
        let heavy = check_mlp(&mlp(&[7, 2100, 2100, 35]), "observation", 7, 35).unwrap_err();
        assert!(heavy.contains("weights; at most"), "{heavy}");
        let twice = edited(&good, |m| m.opset_import.push(m.opset_import[0].clone()));
        assert!(check_mlp(&twice, "observation", 7, 35).unwrap_err().contains("twice"));
        let double = edited(&good, |m| m.graph.as_mut().unwrap().initializer[0].data_type = 11);
        assert!(check_mlp(&double, "observation", 7, 35).unwrap_err().contains("not float32"));
    }
}
