//! A reader of Python pickles, enough for ScenarioNet's scenario files:
//! the opcodes of protocols 2 to 5 that build plain data (dicts, lists,
//! tuples, sets, numbers, strings, bytes) and numpy's array and scalar
//! reconstruction, nothing that runs code.
//!
//! Python's unpickler calls whatever global the stream names; this one knows
//! three (`numpy…_reconstruct`, `numpy.dtype`, `numpy…scalar`) and keeps any
//! other call as an opaque [`Value::Call`], so a hostile file can name any
//! function and still only produce data. Values live in an arena and refer to
//! each other by [`Id`], so shared and self-referencing containers (the
//! legacy WOMD files hold a dict that contains itself) cost nothing and
//! cannot loop. Every length is checked against the bytes that are left,
//! so a forged length allocates nothing.

use anyhow::{anyhow, bail, Context, Result};
use std::collections::HashMap;

/// A value's place in the [`Pickle`]'s arena.
pub type Id = usize;

/// Element type of a numpy array.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    /// `f4`, `f8`.
    Float(u8),
    /// `i1` … `i8`.
    Int(u8),
    /// `u1` … `u8`.
    Uint(u8),
    /// `b1`.
    Bool,
}

impl Dtype {
    fn parse(code: &str) -> Option<Self> {
        let (kind, size) = code.split_at(code.len().checked_sub(1).filter(|_| code.len() == 2)?);
        let size: u8 = size.parse().ok()?;
        match (kind, size) {
            ("f", 4 | 8) => Some(Self::Float(size)),
            ("i", 1 | 2 | 4 | 8) => Some(Self::Int(size)),
            ("u", 1 | 2 | 4 | 8) => Some(Self::Uint(size)),
            ("b", 1) => Some(Self::Bool),
            _ => None,
        }
    }

    fn size(self) -> usize {
        match self {
            Self::Float(s) | Self::Int(s) | Self::Uint(s) => s as usize,
            Self::Bool => 1,
        }
    }
}

/// A numpy array: shape and elements as `f64`, C order.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Elements, row-major.
    pub data: Vec<f64>,
}

/// One value of the stream.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// `True`, `False`.
    Bool(bool),
    /// An integer that fits `i64`.
    Int(i64),
    /// A float.
    Float(f64),
    /// A string.
    Str(String),
    /// Bytes.
    Bytes(Vec<u8>),
    /// A list.
    List(Vec<Id>),
    /// A tuple.
    Tuple(Vec<Id>),
    /// A dict, in insertion order.
    Dict(Vec<(Id, Id)>),
    /// A set or frozenset.
    Set(Vec<Id>),
    /// A global named by the stream (module, name), never looked up.
    Global(String, String),
    /// A numpy dtype, before or after its state.
    Dtype(Option<Dtype>),
    /// A numpy array (empty until its `BUILD`).
    Array(Array),
    /// Any other call: the callable and its arguments, kept as data.
    Call(Id, Id),
}

/// A whole pickle, read: the arena and the root value.
#[derive(Debug)]
pub struct Pickle {
    values: Vec<Value>,
    /// The value the stream returned.
    pub root: Id,
}

/// Largest number of values one file may make: ScenarioNet's largest
/// shared file makes about a million; past this it is no scenario.
pub const MAX_VALUES: usize = 1 << 24;

#[derive(Clone, Copy)]
enum Slot {
    Value(Id),
    Mark,
}

struct Machine<'a> {
    input: &'a [u8],
    at: usize,
    values: Vec<Value>,
    stack: Vec<Slot>,
    memo: HashMap<u64, Id>,
}

impl<'a> Machine<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.input.len())
            .ok_or_else(|| {
                anyhow!(
                    "truncated: {n} bytes wanted at byte {}, {} left",
                    self.at,
                    self.input.len() - self.at
                )
            })?;
        let bytes = &self.input[self.at..end];
        self.at = end;
        Ok(bytes)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<usize> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]) as usize)
    }
    fn u32(&mut self) -> Result<usize> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }
    fn u64(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        Ok(u64::from_le_bytes(b.try_into().unwrap_or_default()))
    }
    fn len64(&mut self) -> Result<usize> {
        usize::try_from(self.u64()?).map_err(|_| anyhow!("a length past memory"))
    }
    fn line(&mut self) -> Result<&'a str> {
        let rest = &self.input[self.at..];
        let end = rest
            .iter()
            .position(|&b| b == b'\n')
            .context("truncated: a line without its end")?;
        self.at += end + 1;
        std::str::from_utf8(&rest[..end]).context("a line that is not UTF-8")
    }
    fn text(bytes: &[u8]) -> Result<String> {
        String::from_utf8(bytes.to_vec()).context("a string that is not UTF-8")
    }

    fn push_value(&mut self, v: Value) -> Result<()> {
        if self.values.len() >= MAX_VALUES {
            bail!("more than {MAX_VALUES} values");
        }
        self.values.push(v);
        self.stack.push(Slot::Value(self.values.len() - 1));
        Ok(())
    }
    fn pop(&mut self) -> Result<Id> {
        match self.stack.pop() {
            Some(Slot::Value(id)) => Ok(id),
            Some(Slot::Mark) => bail!("a mark where a value was expected"),
            None => bail!("stack underflow"),
        }
    }
    fn top(&self) -> Result<Id> {
        match self.stack.last() {
            Some(Slot::Value(id)) => Ok(*id),
            Some(Slot::Mark) => bail!("a mark where a value was expected"),
            None => bail!("stack underflow"),
        }
    }
    /// The values above the topmost mark, the mark removed.
    fn pop_mark(&mut self) -> Result<Vec<Id>> {
        let mark = self
            .stack
            .iter()
            .rposition(|s| matches!(s, Slot::Mark))
            .context("no mark on the stack")?;
        let items = self.stack.split_off(mark + 1);
        self.stack.pop();
        Ok(items
            .into_iter()
            .filter_map(|s| match s {
                Slot::Value(id) => Some(id),
                Slot::Mark => None,
            })
            .collect())
    }
    fn str_of(&self, id: Id) -> Option<&str> {
        match self.values.get(id) {
            Some(Value::Str(s)) => Some(s),
            _ => None,
        }
    }

    fn extend(&mut self, target: Id, items: Vec<Id>) -> Result<()> {
        match self.values.get_mut(target) {
            Some(Value::List(list)) => list.extend(items),
            Some(Value::Set(set)) => set.extend(items),
            _ => bail!("APPEND or ADDITEMS to something that is not a list or set"),
        }
        Ok(())
    }
    fn set_items(&mut self, target: Id, items: Vec<Id>) -> Result<()> {
        if !items.len().is_multiple_of(2) {
            bail!("SETITEMS with an odd number of values");
        }
        let Some(Value::Dict(dict)) = self.values.get_mut(target) else {
            bail!("SETITEM to something that is not a dict");
        };
        dict.extend(items.chunks_exact(2).map(|kv| (kv[0], kv[1])));
        Ok(())
    }

    /// `REDUCE`: numpy's constructors become their values; any other call stays data.
    fn reduce(&mut self, func: Id, args: Id) -> Result<Value> {
        let name = match self.values.get(func) {
            Some(Value::Global(module, name)) => Some((module.as_str(), name.as_str())),
            _ => None,
        };
        let arg = |i: usize| match self.values.get(args) {
            Some(Value::Tuple(items)) => items.get(i).copied(),
            _ => None,
        };
        Ok(match name {
            Some(("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct")) => Value::Array(Array {
                shape: vec![0],
                data: Vec::new(),
            }),
            Some(("numpy", "dtype")) => {
                let code = arg(0)
                    .and_then(|a| self.str_of(a))
                    .context("numpy.dtype without a type code")?;
                Value::Dtype(Some(
                    Dtype::parse(code).with_context(|| format!("numpy dtype `{code}` is not supported"))?,
                ))
            }
            Some(("numpy.core.multiarray" | "numpy._core.multiarray", "scalar")) => {
                let dtype = match arg(0).and_then(|a| self.values.get(a)) {
                    Some(Value::Dtype(Some(d))) => *d,
                    _ => bail!("numpy scalar without a dtype"),
                };
                let raw = match arg(1).and_then(|a| self.values.get(a)) {
                    Some(Value::Bytes(b)) => b.clone(),
                    Some(Value::Str(s)) => s.chars().map(|c| c as u32 as u8).collect(),
                    _ => bail!("numpy scalar without its bytes"),
                };
                let data = decode_elements(dtype, '<', &raw, 1)?;
                Value::Float(data[0])
            }
            _ => Value::Call(func, args),
        })
    }

    /// `BUILD`: a dtype's byte order, an array's shape and data; other states are kept aside.
    fn build(&mut self, target: Id, state: Id) -> Result<()> {
        let items = match self.values.get(state) {
            Some(Value::Tuple(items)) => items.clone(),
            _ => return Ok(()),
        };
        match self.values.get(target) {
            Some(Value::Dtype(_)) => {
                if let Some(order) = items.get(1).and_then(|&i| self.str_of(i)) {
                    if order == ">" {
                        bail!("big-endian numpy arrays are not supported");
                    }
                }
                Ok(())
            }
            Some(Value::Array(_)) => {
                // (version, shape, dtype, is_fortran, data)
                let [_, shape, dtype, fortran, raw] = items[..] else {
                    bail!("a numpy array state of {} items, not 5", items.len());
                };
                let shape: Vec<usize> = match self.values.get(shape) {
                    Some(Value::Tuple(dims)) => dims
                        .iter()
                        .map(|&d| match self.values.get(d) {
                            Some(Value::Int(n)) => usize::try_from(*n).map_err(|_| anyhow!("negative array dimension")),
                            _ => bail!("an array dimension that is not an integer"),
                        })
                        .collect::<Result<_>>()?,
                    _ => bail!("a numpy array without its shape"),
                };
                let dtype = match self.values.get(dtype) {
                    Some(Value::Dtype(Some(d))) => *d,
                    _ => bail!("a numpy array without a supported dtype"),
                };
                if matches!(self.values.get(fortran), Some(Value::Bool(true))) && shape.len() > 1 {
                    bail!("Fortran-order numpy arrays are not supported");
                }
                let count = shape
                    .iter()
                    .try_fold(1usize, |n, &d| n.checked_mul(d))
                    .context("an array too large for memory")?;
                let data = match self.values.get(raw) {
                    Some(Value::Bytes(b)) => decode_elements(dtype, '<', b, count)?,
                    // Protocol 2 writes the data as a latin-1 string.
                    Some(Value::Str(s)) => {
                        let b: Vec<u8> = s.chars().map(|c| c as u32 as u8).collect();
                        decode_elements(dtype, '<', &b, count)?
                    }
                    _ => bail!("a numpy array without its data bytes (object arrays are not supported)"),
                };
                self.values[target] = Value::Array(Array { shape, data });
                Ok(())
            }
            _ => Ok(()),
        }
    }

    fn run(mut self) -> Result<Pickle> {
        loop {
            let at = self.at;
            let op = self.u8().context("truncated: no STOP")?;
            self.step(op)
                .with_context(|| format!("opcode 0x{op:02x} at byte {at}"))?;
            if op == b'.' {
                let root = self.pop().context("STOP with an empty stack")?;
                return Ok(Pickle {
                    values: self.values,
                    root,
                });
            }
        }
    }

    fn step(&mut self, op: u8) -> Result<()> {
        match op {
            0x80 => {
                let proto = self.u8()?;
                if proto > 5 {
                    bail!("pickle protocol {proto} is newer than 5");
                }
            }
            0x95 => {
                self.u64()?; // FRAME: a length hint only.
            }
            b'(' => self.stack.push(Slot::Mark),
            b'.' => {}
            b'0' => {
                self.stack.pop().context("POP of an empty stack")?;
            }
            b'1' => {
                self.pop_mark()?;
            }
            b'2' => {
                let top = self.top()?;
                self.stack.push(Slot::Value(top));
            }
            b'}' => self.push_value(Value::Dict(Vec::new()))?,
            b']' => self.push_value(Value::List(Vec::new()))?,
            b')' => self.push_value(Value::Tuple(Vec::new()))?,
            0x8f => self.push_value(Value::Set(Vec::new()))?,
            b'N' => self.push_value(Value::None)?,
            0x88 => self.push_value(Value::Bool(true))?,
            0x89 => self.push_value(Value::Bool(false))?,
            b'J' => {
                let b = self.take(4)?;
                self.push_value(Value::Int(i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as i64))?;
            }
            b'K' => {
                let v = self.u8()?;
                self.push_value(Value::Int(v as i64))?;
            }
            b'M' => {
                let v = self.u16()?;
                self.push_value(Value::Int(v as i64))?;
            }
            0x8a => {
                let n = self.u8()? as usize;
                let b = self.take(n)?;
                if n > 8 {
                    bail!("an integer of {n} bytes does not fit 64 bits");
                }
                let mut v = [if b.last().is_some_and(|&x| x & 0x80 != 0) {
                    0xff
                } else {
                    0
                }; 8];
                v[..n].copy_from_slice(b);
                self.push_value(Value::Int(i64::from_le_bytes(v)))?;
            }
            b'G' => {
                let b = self.take(8)?;
                self.push_value(Value::Float(f64::from_be_bytes(b.try_into().unwrap_or_default())))?;
            }
            b'I' => {
                let line = self.line()?;
                let v = match line {
                    "01" => Value::Bool(true),
                    "00" => Value::Bool(false),
                    _ => Value::Int(line.trim().parse().with_context(|| format!("INT `{line}`"))?),
                };
                self.push_value(v)?;
            }
            b'F' => {
                let line = self.line()?;
                self.push_value(Value::Float(
                    line.trim().parse().with_context(|| format!("FLOAT `{line}`"))?,
                ))?;
            }
            0x8c => {
                let n = self.u8()? as usize;
                let s = Self::text(self.take(n)?)?;
                self.push_value(Value::Str(s))?;
            }
            b'X' => {
                let n = self.u32()?;
                let s = Self::text(self.take(n)?)?;
                self.push_value(Value::Str(s))?;
            }
            0x8d => {
                let n = self.len64()?;
                let s = Self::text(self.take(n)?)?;
                self.push_value(Value::Str(s))?;
            }
            b'U' => {
                let n = self.u8()? as usize;
                let s = self.take(n)?.iter().map(|&b| b as char).collect();
                self.push_value(Value::Str(s))?;
            }
            b'T' => {
                let n = self.u32()?;
                let s = self.take(n)?.iter().map(|&b| b as char).collect();
                self.push_value(Value::Str(s))?;
            }
            b'C' => {
                let n = self.u8()? as usize;
                let b = self.take(n)?.to_vec();
                self.push_value(Value::Bytes(b))?;
            }
            b'B' => {
                let n = self.u32()?;
                let b = self.take(n)?.to_vec();
                self.push_value(Value::Bytes(b))?;
            }
            0x8e | 0x96 => {
                let n = self.len64()?;
                let b = self.take(n)?.to_vec();
                self.push_value(Value::Bytes(b))?;
            }
            b't' => {
                let items = self.pop_mark()?;
                self.push_value(Value::Tuple(items))?;
            }
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                let mut items = Vec::with_capacity(n);
                for _ in 0..n {
                    items.push(self.pop()?);
                }
                items.reverse();
                self.push_value(Value::Tuple(items))?;
            }
            b'l' => {
                let items = self.pop_mark()?;
                self.push_value(Value::List(items))?;
            }
            b'd' => {
                let items = self.pop_mark()?;
                if !items.len().is_multiple_of(2) {
                    bail!("DICT with an odd number of values");
                }
                let pairs = items.chunks_exact(2).map(|kv| (kv[0], kv[1])).collect();
                self.push_value(Value::Dict(pairs))?;
            }
            0x91 => {
                let items = self.pop_mark()?;
                self.push_value(Value::Set(items))?;
            }
            b'a' => {
                let item = self.pop()?;
                let list = self.top()?;
                self.extend(list, vec![item])?;
            }
            b'e' => {
                let items = self.pop_mark()?;
                let list = self.top()?;
                self.extend(list, items)?;
            }
            0x90 => {
                let items = self.pop_mark()?;
                let set = self.top()?;
                self.extend(set, items)?;
            }
            b's' => {
                let value = self.pop()?;
                let key = self.pop()?;
                let dict = self.top()?;
                self.set_items(dict, vec![key, value])?;
            }
            b'u' => {
                let items = self.pop_mark()?;
                let dict = self.top()?;
                self.set_items(dict, items)?;
            }
            0x94 => {
                let top = self.top()?;
                let key = self.memo.len() as u64;
                self.memo.insert(key, top);
            }
            b'q' => {
                let key = self.u8()? as u64;
                let top = self.top()?;
                self.memo.insert(key, top);
            }
            b'r' => {
                let key = self.u32()? as u64;
                let top = self.top()?;
                self.memo.insert(key, top);
            }
            b'p' => {
                let key: u64 = self.line()?.trim().parse().context("PUT key")?;
                let top = self.top()?;
                self.memo.insert(key, top);
            }
            b'h' | b'j' | b'g' => {
                let key = match op {
                    b'h' => self.u8()? as u64,
                    b'j' => self.u32()? as u64,
                    _ => self.line()?.trim().parse().context("GET key")?,
                };
                let id = *self
                    .memo
                    .get(&key)
                    .with_context(|| format!("memo {key} was never stored"))?;
                self.stack.push(Slot::Value(id));
            }
            0x93 => {
                let name = self.pop()?;
                let module = self.pop()?;
                let (Some(module), Some(name)) = (self.str_of(module), self.str_of(name)) else {
                    bail!("STACK_GLOBAL of something other than two strings");
                };
                let v = Value::Global(module.to_string(), name.to_string());
                self.push_value(v)?;
            }
            b'c' => {
                let module = self.line()?.to_string();
                let name = self.line()?.to_string();
                self.push_value(Value::Global(module, name))?;
            }
            b'R' => {
                let args = self.pop()?;
                let func = self.pop()?;
                let v = self.reduce(func, args)?;
                self.push_value(v)?;
            }
            0x81 => {
                // NEWOBJ: cls.__new__(cls, *args), kept as a call.
                let args = self.pop()?;
                let cls = self.pop()?;
                self.push_value(Value::Call(cls, args))?;
            }
            b'b' => {
                let state = self.pop()?;
                let target = self.top()?;
                self.build(target, state)?;
            }
            _ => bail!("opcode 0x{op:02x} is not supported (not a ScenarioNet pickle?)"),
        }
        Ok(())
    }
}

/// Little-endian elements of `dtype` as `f64`; exactly `count` of them.
fn decode_elements(dtype: Dtype, _order: char, raw: &[u8], count: usize) -> Result<Vec<f64>> {
    let size = dtype.size();
    if Some(raw.len()) != count.checked_mul(size) {
        bail!(
            "a numpy array of {count} elements of {size} bytes holds {} bytes",
            raw.len()
        );
    }
    Ok(raw
        .chunks_exact(size)
        .map(|b| {
            let mut w = [0u8; 8];
            w[..size].copy_from_slice(b);
            match dtype {
                Dtype::Float(4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                Dtype::Float(_) => f64::from_le_bytes(w),
                Dtype::Int(s) => {
                    let shift = 64 - 8 * s as u32;
                    ((i64::from_le_bytes(w) << shift) >> shift) as f64
                }
                Dtype::Uint(_) => u64::from_le_bytes(w) as f64,
                Dtype::Bool => f64::from(b[0] != 0),
            }
        })
        .collect())
}

impl Pickle {
    /// Reads a whole pickle.
    pub fn parse(input: &[u8]) -> Result<Self> {
        Machine {
            input,
            at: 0,
            values: Vec::new(),
            stack: Vec::new(),
            memo: HashMap::new(),
        }
        .run()
    }

    /// The value at `id`.
    pub fn get(&self, id: Id) -> &Value {
        self.values.get(id).unwrap_or(&Value::None)
    }

    /// A dict's entry under the string `key`.
    pub fn field(&self, dict: Id, key: &str) -> Option<Id> {
        match self.get(dict) {
            Value::Dict(pairs) => pairs
                .iter()
                .rev()
                .find(|(k, _)| matches!(self.get(*k), Value::Str(s) if s == key))
                .map(|&(_, v)| v),
            _ => None,
        }
    }

    /// A dict's entries with their keys as text (strings, or integers written out).
    pub fn entries(&self, dict: Id) -> Vec<(String, Id)> {
        match self.get(dict) {
            Value::Dict(pairs) => pairs
                .iter()
                .filter_map(|&(k, v)| Some((self.key_text(k)?, v)))
                .collect(),
            _ => Vec::new(),
        }
    }

    fn key_text(&self, id: Id) -> Option<String> {
        match self.get(id) {
            Value::Str(s) => Some(s.clone()),
            Value::Int(i) => Some(i.to_string()),
            _ => None,
        }
    }

    /// A string (or an integer written out: ids come as either).
    pub fn text(&self, id: Id) -> Option<String> {
        self.key_text(id)
    }

    /// A number (ints, floats, bools, numpy scalars and one-element arrays).
    pub fn number(&self, id: Id) -> Option<f64> {
        match self.get(id) {
            Value::Int(i) => Some(*i as f64),
            Value::Float(f) => Some(*f),
            Value::Bool(b) => Some(f64::from(*b)),
            Value::Array(a) if a.data.len() == 1 => Some(a.data[0]),
            _ => None,
        }
    }

    /// The items of a list, tuple or set.
    pub fn items(&self, id: Id) -> &[Id] {
        match self.get(id) {
            Value::List(v) | Value::Tuple(v) | Value::Set(v) => v,
            _ => &[],
        }
    }

    /// A numeric array from a numpy array or nested lists and tuples of
    /// numbers (one level of nesting: rows of equal length).
    pub fn array(&self, id: Id) -> Result<Array> {
        match self.get(id) {
            Value::Array(a) => Ok(a.clone()),
            Value::List(items) | Value::Tuple(items) => {
                let mut data = Vec::new();
                let mut width = None;
                for &item in items {
                    if let Some(v) = self.number(item) {
                        if width.is_some_and(|w| w != 0) {
                            bail!("a list mixing numbers and rows");
                        }
                        width = Some(0);
                        data.push(v);
                    } else {
                        let row: Vec<f64> = self
                            .items(item)
                            .iter()
                            .map(|&x| self.number(x).context("a row holding something other than numbers"))
                            .collect::<Result<_>>()?;
                        if width.is_some_and(|w| w != row.len()) || row.is_empty() {
                            bail!("rows of different lengths");
                        }
                        width = Some(row.len());
                        data.extend(row);
                    }
                }
                let shape = match width {
                    Some(0) | None => vec![data.len()],
                    Some(w) => vec![data.len() / w, w],
                };
                Ok(Array { shape, data })
            }
            other => bail!("{} where an array was expected", kind(other)),
        }
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::None => "None",
        Value::Bool(_) => "a bool",
        Value::Int(_) => "an int",
        Value::Float(_) => "a float",
        Value::Str(_) => "a string",
        Value::Bytes(_) => "bytes",
        Value::List(_) => "a list",
        Value::Tuple(_) => "a tuple",
        Value::Dict(_) => "a dict",
        Value::Set(_) => "a set",
        Value::Global(..) => "a global",
        Value::Dtype(_) => "a dtype",
        Value::Array(_) => "an array",
        Value::Call(..) => "an object",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Written by CPython 3.11's pickle, protocol 4:
    // pickle.dumps({'a': [1, 2.5, 'x'], 'b': (True, None), 'c': -70000}, 4)
    const PLAIN: &[u8] = b"\x80\x04\x95-\x00\x00\x00\x00\x00\x00\x00}\x94(\x8c\x01a\x94]\x94(K\x01G@\x04\x00\x00\x00\x00\x00\x00\x8c\x01x\x94e\x8c\x01b\x94\x88N\x86\x94\x8c\x01c\x94J\x90\xee\xfe\xffu.";

    #[test]
    fn plain_data_reads_as_python_wrote_it() {
        let p = Pickle::parse(PLAIN).unwrap();
        let a = p.field(p.root, "a").unwrap();
        let items: Vec<&Value> = p.items(a).iter().map(|&i| p.get(i)).collect();
        assert_eq!(items, [&Value::Int(1), &Value::Float(2.5), &Value::Str("x".into())]);
        let b = p.field(p.root, "b").unwrap();
        assert_eq!(
            p.items(b).iter().map(|&i| p.get(i)).collect::<Vec<_>>(),
            [&Value::Bool(true), &Value::None]
        );
        assert_eq!(p.number(p.field(p.root, "c").unwrap()), Some(-70000.0));
    }

    #[test]
    fn a_numpy_array_is_reconstructed() {
        // pickle.dumps(np.array([[1.5, -2.0], [3.0, 4.25]], dtype='f4'), 4), numpy 2.4
        let bytes: &[u8] = b"\x80\x04\x95\x9b\x00\x00\x00\x00\x00\x00\x00\x8c\x16numpy._core.multiarray\x94\x8c\x0c_reconstruct\x94\x93\x94\x8c\x05numpy\x94\x8c\x07ndarray\x94\x93\x94K\x00\x85\x94C\x01b\x94\x87\x94R\x94(K\x01K\x02K\x02\x86\x94h\x03\x8c\x05dtype\x94\x93\x94\x8c\x02f4\x94\x89\x88\x87\x94R\x94(K\x03\x8c\x01<\x94NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00t\x94b\x89C\x10\x00\x00\xc0?\x00\x00\x00\xc0\x00\x00@@\x00\x00\x88@\x94t\x94b.";
        let p = Pickle::parse(bytes).unwrap();
        let a = p.array(p.root).unwrap();
        assert_eq!(a.shape, [2, 2]);
        assert_eq!(a.data, [1.5, -2.0, 3.0, 4.25]);
    }

    #[test]
    fn damage_is_an_error_never_a_panic() {
        for cut in 0..PLAIN.len() - 1 {
            assert!(Pickle::parse(&PLAIN[..cut]).is_err(), "cut at {cut}");
        }
        // A forged length allocates nothing and says why.
        let forged = b"\x80\x04\x8e\xff\xff\xff\xff\xff\xff\xff\x7f.";
        let err = format!("{:#}", Pickle::parse(forged).unwrap_err());
        assert!(err.contains("truncated"), "{err}");
        // Code is never run: an unknown global's call stays data.
        let call = b"\x80\x04\x8c\x02os\x8c\x06system\x93\x8c\x02ls\x85R.";
        let p = Pickle::parse(call).unwrap();
        assert!(matches!(p.get(p.root), Value::Call(..)));
    }

    #[test]
    fn a_dict_may_contain_itself() {
        // d = {}; d['type'] = d; pickle.dumps(d, 4)
        let bytes = b"\x80\x04\x95\r\x00\x00\x00\x00\x00\x00\x00}\x94\x8c\x04type\x94h\x00s.";
        let p = Pickle::parse(bytes).unwrap();
        assert_eq!(p.field(p.root, "type"), Some(p.root));
    }
}
