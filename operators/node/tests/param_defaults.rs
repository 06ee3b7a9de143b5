//! `param_defaults`: the optional params' defaults are read off the params struct, and every
//! way the docs can disagree with that struct is an error that names the param.

use gasflow_node::{DefaultsError, ParamDoc, param_defaults};
use serde::{Deserialize, Serialize};

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct Params {
    scene: String,
    #[serde(default = "default_friction")]
    friction: f32,
    #[serde(default, rename = "loop")]
    looping: bool,
    #[serde(default)]
    part: Option<String>,
}

fn default_friction() -> f32 {
    0.6
}

const SCENE: ParamDoc = ParamDoc::required("scene", "path", "scene_0000", "the scene");
const FRICTION: ParamDoc = ParamDoc::optional("friction", "number", "mu");
const LOOP: ParamDoc = ParamDoc::optional("loop", "bool", "forever");
const PART: ParamDoc = ParamDoc::optional("part", "name", "the part");

#[test]
fn defaults_are_the_structs() {
    let d = param_defaults::<Params>(&[SCENE, FRICTION, LOOP, PART]).unwrap();
    // The f32 keeps its short form (not 0.6000000238418579); the required param is left out.
    assert_eq!(
        serde_json::Value::Object(d).to_string(),
        r#"{"friction":0.6,"loop":false,"part":null}"#
    );
}

fn error(docs: &[ParamDoc]) -> String {
    param_defaults::<Params>(docs).unwrap_err().to_string()
}

#[test]
fn an_undocumented_field_is_named() {
    assert_eq!(
        error(&[SCENE, FRICTION, LOOP]),
        "field `part` of the params is not documented (documented: friction, loop, scene)"
    );
}

#[test]
fn a_documented_param_that_is_no_field_is_named() {
    let docs = [
        SCENE,
        FRICTION,
        LOOP,
        PART,
        ParamDoc::optional("rate", "number", ""),
    ];
    assert_eq!(
        error(&docs),
        "param `rate` is documented but is no field of the params (fields: friction, loop, part, scene)"
    );
}

#[test]
fn a_required_field_documented_as_optional_is_named() {
    let scene = ParamDoc::optional("scene", "path", "the scene");
    assert_eq!(
        error(&[scene, FRICTION, LOOP, PART]),
        "the required params' examples `{}` are not valid params: params: missing field `scene`"
    );
}

#[test]
fn an_optional_field_documented_as_required_is_named() {
    let friction = ParamDoc::required("friction", "number", "0.5", "mu");
    assert!(matches!(
        param_defaults::<Params>(&[SCENE, friction, LOOP, PART]),
        Err(DefaultsError::NotRequired { name: "friction" })
    ));
}

#[test]
fn an_example_of_the_wrong_type_is_named() {
    let friction = ParamDoc::required("friction", "number", "high", "mu");
    let e = error(&[SCENE, friction, LOOP, PART]);
    assert!(
        e.starts_with("the required params' examples `scene: scene_0000, friction: high`"),
        "{e}"
    );
}

#[test]
fn a_param_documented_twice_is_named() {
    assert_eq!(
        error(&[SCENE, FRICTION, LOOP, PART, LOOP]),
        "param `loop` is documented twice"
    );
}
