//! Enums whose variants are the values of one field on the wire.

/// Declares a field-less enum with an explicit value per variant, and `from_raw`: the one way
/// a received value becomes a variant (`None` for any value no variant has). `as` gives the
/// value back.
///
/// ```
/// protocol::wire_enum! {
///     #[derive(Debug, Clone, Copy, PartialEq, Eq)]
///     pub enum Light: u8 { Off = 0, On = 1 }
/// }
/// assert_eq!(Light::from_raw(1), Some(Light::On));
/// assert_eq!(Light::from_raw(2), None);
/// assert_eq!(Light::On as u8, 1);
/// ```
#[macro_export]
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident : $repr:ident {
            $( $(#[$variant_meta:meta])* $variant:ident = $value:expr ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr($repr)]
        $vis enum $name {
            $( $(#[$variant_meta])* $variant = $value ),+
        }

        impl $name {
            /// The variant whose value on the wire is `raw`; `None` for a value no variant has.
            // Qualified: an enum of the macro may have a variant called `None`.
            pub const fn from_raw(raw: $repr) -> ::core::option::Option<Self> {
                $( if raw == $value { return ::core::option::Option::Some(Self::$variant); } )+
                ::core::option::Option::None
            }
        }
    };
}
