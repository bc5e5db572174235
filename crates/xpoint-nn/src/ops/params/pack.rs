//! The parts of a packed variable ([`super::Scope::pack`]).

use candle_core::{Tensor, Var};

use crate::Result;

/// A member of a packed variable.
#[derive(Clone, Copy, Debug)]
pub enum PackPart<'a> {
    /// A parameter, named under the scope, of this shape.
    Param(&'a str, &'a [usize]),
    /// Values of no parameter, which stay zero as long as nothing writes the pack as a whole
    /// (the key bias that a SwinV2 qkv projection does not have, say).
    Zeros(usize),
}

/// Where a packed parameter lives in its pack.
#[derive(Clone, Debug)]
pub(super) struct Part {
    pub pack: String,
    pub offset: usize,
    pub shape: Vec<usize>,
    /// Whether its first `get` has drawn its initial values.
    pub initialised: bool,
}

impl Part {
    fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// The part of a pack-shaped tensor (a value or a gradient), in the part's shape.
    pub fn cut(&self, packed: &Tensor) -> Result<Tensor> {
        Ok(packed
            .narrow(0, self.offset, self.len())?
            .reshape(self.shape.as_slice())?)
    }

    /// Its view of the pack's values: on the autograd graph, so that gradients reach the
    /// pack.
    pub fn view(&self, pack: &Var) -> Result<Tensor> {
        self.cut(pack.as_tensor())
    }

    /// Writes `value` (f32 on the CPU, the part's shape) into the pack, in place.
    pub fn write(&self, pack: &Var, value: &Tensor) -> Result<()> {
        // A copy: `value` may be a view of this very pack.
        let flat = value.flatten_all()?.copy()?;
        pack.as_tensor().slice_set(&flat, 0, self.offset)?;
        Ok(())
    }
}
