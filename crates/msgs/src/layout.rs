//! Self-describing layouts: every payload can print the exact `#[repr(C)]` layout it was compiled
//! with (type names, field names, offsets, sizes). The MCAP recorder stores that text as the
//! channel's schema, so a reader compares it with its own and detects an old log instead of
//! misreading it.

use core::fmt::Write as _;

/// A type whose memory layout can be described as text.
pub trait Describe {
    /// Returns the type expression (`f32`, `[f32; 3]`, `Header`) and appends the definitions of
    /// any named structs it depends on to `defs` (each once, dependencies first).
    fn describe(defs: &mut Vec<(&'static str, String)>) -> String;
}

macro_rules! describe_primitive {
    ($($t:ty),*) => {$(
        impl Describe for $t {
            fn describe(_: &mut Vec<(&'static str, String)>) -> String {
                stringify!($t).to_string()
            }
        }
    )*};
}
describe_primitive!(u8, u16, u32, u64, i8, i16, i32, i64, f32, f64);

impl<T: Describe, const N: usize> Describe for [T; N] {
    fn describe(defs: &mut Vec<(&'static str, String)>) -> String {
        format!("[{}; {}]", T::describe(defs), N)
    }
}

/// One field of a described struct.
#[derive(Debug, Clone, Copy)]
pub struct FieldLayout {
    /// Field name.
    pub name: &'static str,
    /// Byte offset inside the struct.
    pub offset: usize,
    /// Size in bytes.
    pub size: usize,
}

/// Writes the definition of one struct: `struct Name size=S align=A { name: ty @off; ... }`.
pub fn struct_definition(
    name: &'static str,
    size: usize,
    align: usize,
    fields: &[(FieldLayout, String)],
) -> String {
    let mut s = format!("struct {name} size={size} align={align} {{");
    for (f, ty) in fields {
        let _ = write!(s, " {}: {} @{};", f.name, ty, f.offset);
    }
    s.push_str(" }");
    s
}

/// The full layout text of `T`: every struct it depends on, one per line, `T` last.
pub fn layout_of<T: Describe>() -> String {
    let mut defs = Vec::new();
    let _ = T::describe(&mut defs);
    defs.into_iter()
        .map(|(_, d)| d)
        .collect::<Vec<_>>()
        .join("\n")
}

#[doc(hidden)]
#[cfg(feature = "iceoryx2")]
#[macro_export]
/// The struct of [`pod_struct!`], `ZeroCopySend` (this build of `msgs` has iceoryx2).
macro_rules! __shm_struct {
    ($tyname:literal; $($item:tt)*) => {
        #[derive($crate::ZeroCopySend)]
        #[type_name($tyname)]
        $($item)*
    };
}

#[doc(hidden)]
#[cfg(not(feature = "iceoryx2"))]
#[macro_export]
/// The struct of [`pod_struct!`] (this build of `msgs` has no iceoryx2).
macro_rules! __shm_struct {
    ($tyname:literal; $($item:tt)*) => {
        $($item)*
    };
}

/// Defines a `#[repr(C)]`, `Copy`, padding-free (bytemuck `Pod`) struct that is `ZeroCopySend`
/// (with this crate's `iceoryx2` feature) and implements [`Describe`]. Padding is a compile error (bytemuck), so the bytes of every
/// payload are fully defined and a seeded run logs identical bytes.
#[macro_export]
macro_rules! pod_struct {
    (
        $(#[$meta:meta])*
        pub struct $name:ident : $tyname:literal {
            $( $(#[$fmeta:meta])* pub $field:ident : $fty:ty ),* $(,)?
        }
    ) => {
        $crate::__shm_struct! { $tyname;
            $(#[$meta])*
            #[repr(C)]
            #[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
            pub struct $name {
                $( $(#[$fmeta])* pub $field: $fty ),*
            }
        }

        impl Default for $name {
            fn default() -> Self {
                bytemuck::Zeroable::zeroed()
            }
        }

        impl $crate::layout::Describe for $name {
            fn describe(defs: &mut Vec<(&'static str, String)>) -> String {
                if !defs.iter().any(|(n, _)| *n == $tyname) {
                    let fields = vec![$((
                        $crate::layout::FieldLayout {
                            name: stringify!($field),
                            offset: core::mem::offset_of!($name, $field),
                            size: core::mem::size_of::<$fty>(),
                        },
                        <$fty as $crate::layout::Describe>::describe(defs),
                    )),*];
                    let def = $crate::layout::struct_definition(
                        $tyname,
                        core::mem::size_of::<$name>(),
                        core::mem::align_of::<$name>(),
                        &fields,
                    );
                    defs.push(($tyname, def));
                }
                $tyname.to_string()
            }
        }
    };
}
