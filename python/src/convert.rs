//! Conversions between the core's values and Python's: observations, spaces, delays and
//! the agent's information `I_t`.

use delayrl::env::{AugmentedState, DelayProcess, Dtype, Obs, QueueFill, Space, Timestamps, Transition};
use numpy::{AllowTypeChange, PyArray1, PyArrayLike1, PyArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

/// `obs` as Python sees it: an `int` for a discrete state, a 1-D array of the space's
/// dtype for a box, a `uint8` array `[C, H, W]` for image frames.
pub fn obs_to_py<'py>(py: Python<'py>, obs: &Obs, space: &Space) -> PyResult<Bound<'py, PyAny>> {
    Ok(match obs {
        Obs::Discrete(i) => i.into_pyobject(py)?.into_any(),
        Obs::Vector(v) => match space {
            Space::Box { dtype: Dtype::F32, .. } => {
                let v32: Vec<f32> = v.iter().map(|&x| x as f32).collect();
                PyArray1::from_vec(py, v32).into_any()
            }
            _ => PyArray1::from_slice(py, v).into_any(),
        },
        Obs::Image(f) => {
            let flat = PyArray1::from_slice(py, &f.pixels);
            flat.reshape(f.shape)?.into_any()
        }
    })
}

/// A state from Python for `space`: an integer for a discrete space, an array-like of
/// the right length for a box.
pub fn obs_from_py(obj: &Bound<'_, PyAny>, space: &Space) -> PyResult<Obs> {
    match space {
        Space::Discrete { n } => {
            let i: usize = obj
                .extract()
                .map_err(|_| PyTypeError::new_err(format!("state {obj}: a discrete state is an int in 0..{n}")))?;
            if i >= *n {
                return Err(PyValueError::new_err(format!("state {i} is not in Discrete({n})")));
            }
            Ok(Obs::Discrete(i))
        }
        Space::Box { low, .. } => {
            let v = vector_from_py(obj)?;
            if v.len() != low.len() {
                return Err(PyValueError::new_err(format!(
                    "state has {} coordinates; this space has {}",
                    v.len(),
                    low.len()
                )));
            }
            Ok(Obs::Vector(v))
        }
        Space::Image { .. } => Err(PyValueError::new_err("image states cannot be passed in from Python")),
    }
}

/// A state from Python without a space: an integer is a discrete state, anything else a
/// vector.
pub fn obs_guess(obj: &Bound<'_, PyAny>) -> PyResult<Obs> {
    // An `int` or a numpy integer scalar has `__index__` and no length; an array has both
    // or neither.
    if obj.hasattr("__index__")? && !obj.hasattr("__len__")? {
        let i: usize = obj.extract().map_err(|_| PyValueError::new_err(format!("state {obj} is negative")))?;
        return Ok(Obs::Discrete(i));
    }
    Ok(Obs::Vector(vector_from_py(obj)?))
}

/// A 1-D float vector from any array-like.
pub fn vector_from_py(obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let arr: PyArrayLike1<'_, f64, AllowTypeChange> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("expected a 1-D array of numbers, got {}", type_name(obj))))?;
    Ok(arr.as_array().to_vec())
}

/// The Python type's name of `obj`, for messages.
pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into())
}

/// A space as a plain tuple the Python layer turns into a Gymnasium space:
/// `("discrete", n)`, `("box", low, high, dtype)` or `("image", shape)`.
pub fn space_to_py<'py>(py: Python<'py>, space: &Space) -> PyResult<Bound<'py, PyTuple>> {
    match space {
        Space::Discrete { n } => ("discrete", *n).into_pyobject(py),
        Space::Box { low, high, dtype } => {
            let dtype = match dtype {
                Dtype::F32 => "float32",
                Dtype::F64 => "float64",
            };
            ("box", low.clone(), high.clone(), dtype).into_pyobject(py)
        }
        Space::Image { shape } => ("image", shape.to_vec()).into_pyobject(py),
    }
}

/// A delay given as an `int` (constant) or a string form (`"uniform:3:7"`, `"markov:5:0.2"`).
pub fn delay_from_py(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<DelayProcess> {
    if let Ok(d) = obj.extract::<i64>() {
        return usize::try_from(d)
            .map(DelayProcess::Constant)
            .map_err(|_| PyValueError::new_err(format!("{what}: {d} is negative; a delay is a number of steps >= 0")));
    }
    let text: String = obj.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "{what}: expected an int or a delay string such as 'uniform:3:7', got {}",
            type_name(obj)
        ))
    })?;
    text.parse().map_err(|e: String| PyValueError::new_err(format!("{what}: {e}")))
}

/// The queue fill: `"random"`, `"fixed:K"` or an action index.
pub fn fill_from_py(obj: &Bound<'_, PyAny>) -> PyResult<QueueFill> {
    if let Ok(k) = obj.extract::<usize>() {
        return Ok(QueueFill::Fixed(k));
    }
    let text: String = obj.extract().map_err(|_| {
        PyTypeError::new_err(format!("fill: expected 'random', 'fixed:K' or an int, got {}", type_name(obj)))
    })?;
    match text.parse() {
        // An environment has no q* to fill from; training does (`train(fill="greedy")`).
        Ok(QueueFill::Greedy) => Err(PyValueError::new_err(
            "fill: 'greedy' needs an undelayed q*, and an environment has none; use 'random', 'fixed:K' or an int (training takes fill='greedy')",
        )),
        other => other.map_err(|e: String| PyValueError::new_err(format!("fill: {e}"))),
    }
}

/// `"revealed"` or `"hidden"`.
pub fn timestamps_from_py(text: &str) -> PyResult<Timestamps> {
    text.parse().map_err(|e: String| PyValueError::new_err(format!("timestamps: {e}")))
}

/// Pending actions as an `int64` array.
pub fn actions_to_py<'py>(py: Python<'py>, actions: &[usize]) -> Bound<'py, PyAny> {
    PyArray1::from_vec(py, actions.iter().map(|&a| a as i64).collect::<Vec<_>>()).into_any()
}

/// The info dict of a delayed step: `delayed_obs`, `pending_actions`, `age`,
/// `episode_step` (agent steps since reset), and the undelayed `transitions` it revealed.
pub fn info_dict<'py>(
    py: Python<'py>,
    state: &AugmentedState,
    transitions: &[Transition],
    space: &Space,
) -> PyResult<Bound<'py, PyDict>> {
    let info = PyDict::new(py);
    info.set_item("delayed_obs", obs_to_py(py, &state.state, space)?)?;
    info.set_item("pending_actions", actions_to_py(py, &state.pending_actions))?;
    info.set_item("age", state.age)?;
    info.set_item("episode_step", state.episode_step)?;
    let list = PyList::empty(py);
    for t in transitions {
        list.append(transition_dict(py, t, space)?)?;
    }
    info.set_item("transitions", list)?;
    Ok(info)
}

/// One undelayed transition as a dict.
pub fn transition_dict<'py>(py: Python<'py>, t: &Transition, space: &Space) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("state", obs_to_py(py, &t.state, space)?)?;
    d.set_item("action", t.action)?;
    d.set_item("reward", t.reward)?;
    d.set_item("next_state", obs_to_py(py, &t.next_state, space)?)?;
    d.set_item("terminated", t.terminated)?;
    d.set_item("truncated", t.truncated)?;
    Ok(d)
}
